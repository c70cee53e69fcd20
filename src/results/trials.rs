//! One trial's outcome, a row of `trials.csv`: the record every path (in-process runs,
//! the process trio, merges) writes and every reader (statistics, resume) reads.

use affectrl_shared::config::Setting;

/// One trial's outcome (a row of trials.csv).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialRecord {
    pub setting: Setting,
    pub run: u32,
    pub trial: u32,
    pub steps: u32,
    /// The trial hit the step cap without finding food.
    pub censored: bool,
    /// Steps on which a social reward (given or learned) was applied.
    pub social_steps: u32,
    /// Steps whose judgement never arrived (counted as neutral).
    pub missing_affect: u32,
    pub wall_s: f64,
}

impl TrialRecord {
    pub const CSV_HEADER: &'static str =
        "setting,run,trial,steps,censored,social_steps,missing_affect,wall_s";

    pub fn to_csv(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{:.6}",
            self.setting,
            self.run,
            self.trial,
            self.steps,
            u8::from(self.censored),
            self.social_steps,
            self.missing_affect,
            self.wall_s
        )
    }

    /// Parse a row written by `to_csv`; the error says which field is wrong.
    pub fn from_csv(line: &str) -> Result<TrialRecord, String> {
        let f: Vec<&str> = line.trim_end().split(',').collect();
        if f.len() != 8 {
            return Err(format!("expected 8 fields, found {}", f.len()));
        }
        fn num<T: std::str::FromStr>(s: &str, name: &str) -> Result<T, String> {
            s.parse()
                .map_err(|_| format!("field {name} = {s:?} is not a number"))
        }
        Ok(TrialRecord {
            setting: Setting::parse(f[0]).ok_or_else(|| format!("unknown setting {:?}", f[0]))?,
            run: num(f[1], "run")?,
            trial: num(f[2], "trial")?,
            steps: num(f[3], "steps")?,
            censored: match f[4] {
                "0" => false,
                "1" => true,
                other => return Err(format!("field censored = {other:?} is not 0 or 1")),
            },
            social_steps: num(f[5], "social_steps")?,
            missing_affect: num(f[6], "missing_affect")?,
            wall_s: num(f[7], "wall_s")?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_round_trip() {
        let r = TrialRecord {
            setting: Setting::C,
            run: 3,
            trial: 17,
            steps: 420,
            censored: true,
            social_steps: 5,
            missing_affect: 1,
            wall_s: 0.25,
        };
        assert_eq!(TrialRecord::from_csv(&r.to_csv()).unwrap(), r);
        assert!(TrialRecord::from_csv("c,3,17,x,0,0,0,0.1")
            .unwrap_err()
            .contains("steps"));
    }
}
