//! The processes of this machine as `/proc/PID/stat` describes them, for the benches
//! that watch a session's processes from outside.

/// One process's line of `/proc/PID/stat` (proc(5)), the fields the benches use.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcStat {
    pub pid: u32,
    /// The command name (`comm`, at most 15 bytes).
    pub comm: String,
    pub ppid: u32,
    pub pgrp: u32,
    /// CPU time in clock ticks, user and system.
    pub utime: u64,
    pub stime: u64,
}

/// Parse one `/proc/PID/stat` line: "pid (comm) state ppid pgrp ...". `comm` may hold
/// spaces and parentheses, so it ends at the last ')'.
pub fn parse_stat(pid: u32, stat: &str) -> Option<ProcStat> {
    let (open, close) = (stat.find('(')?, stat.rfind(')')?);
    let fields: Vec<&str> = stat.get(close + 1..)?.split_whitespace().collect();
    // proc(5) numbers the fields from 1; the first after comm is field 3.
    let field = |n: usize| fields.get(n - 3).and_then(|v| v.parse::<u64>().ok());
    Some(ProcStat {
        pid,
        comm: stat.get(open + 1..close)?.to_string(),
        ppid: field(4)? as u32,
        pgrp: field(5)? as u32,
        utime: field(14)?,
        stime: field(15)?,
    })
}

/// Every process readable now (one may end while being read: it is left out).
pub fn processes() -> Vec<ProcStat> {
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    dir.flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter_map(|pid| {
            let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
            parse_stat(pid, &stat)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_command_name_with_spaces_and_parentheses_is_read_whole() {
        let line = "4242 (a (b) c) S 17 4242 4242 0 -1 4194560 100 0 0 0 31 7 0 0 20 0 1 0 1 0 0";
        let s = parse_stat(4242, line).unwrap();
        assert_eq!(s.comm, "a (b) c");
        assert_eq!((s.ppid, s.pgrp, s.utime, s.stime), (17, 4242, 31, 7));
        assert!(parse_stat(1, "1 (x) S 0").is_none());
    }

    #[test]
    fn this_process_is_listed_with_its_parent() {
        let me = std::process::id();
        let s = processes()
            .into_iter()
            .find(|p| p.pid == me)
            .expect("this process");
        assert_eq!(s.ppid, std::os::unix::process::parent_id());
    }
}
