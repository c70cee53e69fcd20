//! A list of run numbers as one short command-line argument: comma-separated items,
//! each a run (`7`), a range (`0-99`) or a range with a step (`0-99998:2`). The
//! launcher hands each agent process its runs this way, so a sweep of 100 000 runs
//! split round-robin over the pairs is one argument of a few characters, not a list
//! longer than the system's limit on a command line.

use std::fmt::Write as _;

/// Why a run list did not parse: the item and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("run list item {item:?}: {why}")]
pub struct RunListError {
    pub item: String,
    pub why: &'static str,
}

/// Runs as a command-line argument (`--runs 0-9,12`): [`parse_run_list`] and
/// [`format_run_list`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunList(pub Vec<u32>);

impl std::str::FromStr for RunList {
    type Err = RunListError;
    fn from_str(text: &str) -> Result<RunList, RunListError> {
        parse_run_list(text).map(RunList)
    }
}

impl std::fmt::Display for RunList {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&format_run_list(&self.0))
    }
}

/// Parse `text` (e.g. `0-9,12,20-30:5`) into its runs, in the order written.
pub fn parse_run_list(text: &str) -> Result<Vec<u32>, RunListError> {
    let mut runs = Vec::new();
    for item in text.split(',') {
        let bad = |why| RunListError {
            item: item.to_string(),
            why,
        };
        let number = |s: &str| s.trim().parse::<u32>().map_err(|_| bad("not a run number"));
        let (range, step) = match item.split_once(':') {
            Some((range, step)) => (range, number(step)?),
            None => (item, 1),
        };
        if step == 0 {
            return Err(bad("the step must be at least 1"));
        }
        match range.split_once('-') {
            Some((first, last)) => {
                let (first, last) = (number(first)?, number(last)?);
                if last < first {
                    return Err(bad("the range ends before it starts"));
                }
                runs.extend((first..=last).step_by(step as usize));
            }
            None if step != 1 => return Err(bad("a step needs a range (first-last:step)")),
            None => runs.push(number(range)?),
        }
    }
    Ok(runs)
}

/// `runs` as a run list that [`parse_run_list`] reads back to the same runs: each
/// longest stretch of equal steps becomes one item.
pub fn format_run_list(runs: &[u32]) -> String {
    let mut text = String::new();
    let mut i = 0;
    while i < runs.len() {
        let first = runs[i];
        // The longest arithmetic stretch from i with a positive step.
        let mut end = i;
        if let Some(&next) = runs.get(i + 1) {
            if next > first {
                let step = next - first;
                end = i + 1;
                while runs
                    .get(end + 1)
                    .is_some_and(|&r| r > runs[end] && r - runs[end] == step)
                {
                    end += 1;
                }
                // Two runs are as short written out as a range.
                if end == i + 1 {
                    end = i;
                }
            }
        }
        if !text.is_empty() {
            text.push(',');
        }
        if end == i {
            let _ = write!(text, "{first}");
            i += 1;
        } else {
            let (last, step) = (runs[end], runs[i + 1] - first);
            let _ = write!(text, "{first}-{last}");
            if step != 1 {
                let _ = write!(text, ":{step}");
            }
            i = end + 1;
        }
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_ranges_and_steps_parse_in_order() {
        assert_eq!(parse_run_list("3").unwrap(), vec![3]);
        assert_eq!(parse_run_list("0-3,7").unwrap(), vec![0, 1, 2, 3, 7]);
        assert_eq!(parse_run_list("1-9:4,2").unwrap(), vec![1, 5, 9, 2]);
        assert_eq!(parse_run_list("0,2,4").unwrap(), vec![0, 2, 4]);
    }

    #[test]
    fn bad_items_are_named() {
        let e = parse_run_list("0-3,x").unwrap_err();
        assert_eq!(e.item, "x");
        assert_eq!(e.to_string(), "run list item \"x\": not a run number");
        assert_eq!(
            parse_run_list("5-2").unwrap_err().why,
            "the range ends before it starts"
        );
        assert_eq!(
            parse_run_list("0-9:0").unwrap_err().why,
            "the step must be at least 1"
        );
        assert_eq!(
            parse_run_list("4:2").unwrap_err().why,
            "a step needs a range (first-last:step)"
        );
        assert!(parse_run_list("").is_err());
    }

    #[test]
    fn a_round_robin_share_of_a_large_sweep_is_one_short_item() {
        let runs: Vec<u32> = (1..100_000).step_by(2).collect();
        assert_eq!(format_run_list(&runs), "1-99999:2");
        let all: Vec<u32> = (0..100_000).collect();
        assert_eq!(format_run_list(&all), "0-99999");
    }

    #[test]
    fn formatted_lists_read_back_to_the_same_runs() {
        let cases: [&[u32]; 8] = [
            &[],
            &[5],
            &[1, 2],
            &[0, 2, 4, 5, 6, 9],
            &[1, 3, 7, 8, 9, 10, 30],
            &[9, 3, 4, 5],
            &[4, 4, 4],
            &[0, 10, 20, 21, 22, 100, 300, 500],
        ];
        for runs in cases {
            let text = format_run_list(runs);
            let back = if runs.is_empty() {
                Vec::new()
            } else {
                parse_run_list(&text).unwrap()
            };
            assert_eq!(back, runs, "{runs:?} as {text:?}");
        }
        assert_eq!(format_run_list(&[1, 3, 7, 8, 9, 10, 30]), "1,3,7-10,30");
    }
}
