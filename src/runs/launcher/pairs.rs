//! The split of a session's agents over world/agent process pairs, and of its runs
//! over the pairs.

/// One world/agent process pair: its agents `first..first + count` and the runs it plays.
#[derive(Debug, Clone)]
pub(super) struct Pair {
    pub(super) first: u32,
    pub(super) count: u32,
    pub(super) runs: Vec<u32>,
}

impl Pair {
    pub(super) fn agents(&self) -> std::ops::Range<u32> {
        self.first..self.first + self.count
    }
}

/// `n` agents in `p` pairs of consecutive agents (the first `n mod p` pairs one more),
/// the i-th of `todo` to pair i mod p.
pub(super) fn split_pairs(n: u32, p: u32, todo: &[u32]) -> Vec<Pair> {
    let mut first = 0;
    (0..p)
        .map(|g| {
            let count = n / p + u32::from(g < n % p);
            let pair = Pair {
                first,
                count,
                runs: todo
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| *i as u32 % p == g)
                    .map(|(_, r)| *r)
                    .collect(),
            };
            first += count;
            pair
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agents_are_consecutive_blocks_and_runs_go_round_robin() {
        let pairs = split_pairs(5, 2, &[0, 1, 2, 3, 4, 7]);
        assert_eq!((pairs[0].first, pairs[0].count), (0, 3));
        assert_eq!((pairs[1].first, pairs[1].count), (3, 2));
        assert_eq!(pairs[0].runs, vec![0, 2, 4]);
        assert_eq!(pairs[1].runs, vec![1, 3, 7]);
        assert_eq!(pairs[1].agents(), 3..5);
    }
}
