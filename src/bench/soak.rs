//! `affectrl bench soak`: a long session under the conditions of a study, watched for
//! leaks. The trio runs several agents with a live source (a video, its judged steps
//! paced), a terminal viewer (`view --frames`) and a results client (`affectrl session
//! records ID`, its lines counted here) attached, and the affect source is replaced
//! every few seconds (`affectrl affect --session ID`). Every `--sample-s` seconds it
//! reads each process's resident memory (`VmRSS`) and open file descriptors from
//! `/proc`, and the session's files in `/dev/shm`; at the end it prints, per process,
//! the growth per hour after the warm-up (a least-squares slope over the samples), and
//! the shared-memory files left once the session ended.
//!
//! The affect processes change with every swap, so they are reported as one role: the
//! slope over the samples of whichever affect process served at the time.

use affectrl_ipc::{self as ipc, Session};
use affectrl_shared::source_spec::SourceSpec;
use anyhow::{bail, Context};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Options of `affectrl bench soak`.
#[derive(Debug, Clone)]
pub struct SoakOptions {
    pub minutes: f64,
    /// Leaks of the warm-up (caches filling, the allocator's first arenas) are not
    /// counted: the slopes start after it.
    pub warmup_minutes: f64,
    pub agents: u32,
    /// The live source the session starts with and every replacement uses.
    pub affect: SourceSpec,
    pub swap_every_s: f64,
    pub sample_every_s: f64,
    /// Seconds a paced judged step lasts (`affect.social_step_s`).
    pub social_step_s: f64,
    /// The `affectrl` binary to run (this one).
    pub exe: PathBuf,
}

/// One reading of one process.
#[derive(Debug, Clone, Serialize)]
pub struct ProcSample {
    pub t_s: f64,
    pub role: String,
    pub pid: u32,
    pub rss_kib: u64,
    pub fds: u64,
}

/// Growth of one role after the warm-up.
#[derive(Debug, Clone, Serialize)]
pub struct RoleGrowth {
    pub role: String,
    pub samples: usize,
    pub rss_kib_start: f64,
    pub rss_kib_per_hour: f64,
    /// `rss_kib_per_hour` as a share of the RSS at the end of the warm-up, in %.
    pub rss_pct_per_hour: f64,
    pub fds_start: f64,
    pub fds_per_hour: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    pub minutes: f64,
    pub warmup_minutes: f64,
    pub agents: u32,
    pub affect: String,
    pub swaps: u64,
    pub records_received: u64,
    pub samples: Vec<ProcSample>,
    /// (seconds, the session's files in /dev/shm) at each sample.
    pub shm: Vec<(f64, usize)>,
    pub growth: Vec<RoleGrowth>,
    /// The session's /dev/shm files after it ended (0 when it cleaned up).
    pub shm_left: usize,
}

/// `VmRSS` (KiB) and the number of open descriptors of `pid`, None once it is gone.
fn read_proc(pid: u32) -> Option<(u64, u64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count() as u64;
    Some((rss, fds))
}

/// The children of `parent` with their command names (`comm`).
fn children_of(parent: u32) -> Vec<(u32, String)> {
    crate::bench::procfs::processes()
        .into_iter()
        .filter(|p| p.ppid == parent)
        .map(|p| (p.pid, p.comm))
        .collect()
}

/// The least-squares slope of y over x (per unit of x), 0 for fewer than two points.
pub fn slope(points: &[(f64, f64)]) -> f64 {
    let n = points.len() as f64;
    if points.len() < 2 {
        return 0.0;
    }
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    if sxx == 0.0 {
        0.0
    } else {
        sxy / sxx
    }
}

/// Per role, the growth per hour of the samples taken after `warmup_s`.
pub fn growth(samples: &[ProcSample], warmup_s: f64) -> Vec<RoleGrowth> {
    let mut by_role: BTreeMap<&str, Vec<&ProcSample>> = BTreeMap::new();
    for s in samples.iter().filter(|s| s.t_s >= warmup_s) {
        by_role.entry(&s.role).or_default().push(s);
    }
    by_role
        .into_iter()
        .map(|(role, s)| {
            let hours = |t: f64| t / 3600.0;
            let rss: Vec<(f64, f64)> = s.iter().map(|p| (hours(p.t_s), p.rss_kib as f64)).collect();
            let fds: Vec<(f64, f64)> = s.iter().map(|p| (hours(p.t_s), p.fds as f64)).collect();
            let rss_start = rss.first().map_or(0.0, |p| p.1);
            let rss_per_hour = slope(&rss);
            RoleGrowth {
                role: role.to_string(),
                samples: s.len(),
                rss_kib_start: rss_start,
                rss_kib_per_hour: rss_per_hour,
                rss_pct_per_hour: if rss_start > 0.0 {
                    100.0 * rss_per_hour / rss_start
                } else {
                    0.0
                },
                fds_start: fds.first().map_or(0.0, |p| p.1),
                fds_per_hour: slope(&fds),
            }
        })
        .collect()
}

/// The printed table.
pub fn soak_table(r: &SoakReport) -> String {
    let mut out = format!(
        "soak: {:.1} min ({:.1} min warm-up not counted), {} agents, affect {} replaced {} times, {} trial records received by the client\n\n",
        r.minutes, r.warmup_minutes, r.agents, r.affect, r.swaps, r.records_received
    );
    out.push_str(&format!(
        "{:<22} {:>8} {:>12} {:>14} {:>10} {:>9} {:>10}\n",
        "process", "samples", "RSS KiB", "RSS KiB / h", "RSS % / h", "fds", "fds / h"
    ));
    for g in &r.growth {
        out.push_str(&format!(
            "{:<22} {:>8} {:>12.0} {:>14.1} {:>10.2} {:>9.0} {:>10.2}\n",
            g.role,
            g.samples,
            g.rss_kib_start,
            g.rss_kib_per_hour,
            g.rss_pct_per_hour,
            g.fds_start,
            g.fds_per_hour
        ));
    }
    let warm: Vec<usize> = r
        .shm
        .iter()
        .filter(|(t, _)| *t >= r.warmup_minutes * 60.0)
        .map(|s| s.1)
        .collect();
    out.push_str(&format!(
        "\nsession files in /dev/shm after the warm-up: min {}, max {}; left after the session ended: {}\n",
        warm.iter().min().copied().unwrap_or(0),
        warm.iter().max().copied().unwrap_or(0),
        r.shm_left
    ));
    out
}

/// Ends a child on drop (SIGINT, then SIGKILL after `grace`), so that an error of the
/// bench leaves nothing running.
struct Reaped {
    child: Child,
    grace: Duration,
}

impl Reaped {
    fn pid(&self) -> u32 {
        self.child.id()
    }

    fn exited(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(Some(_)))
    }

    fn stop(&mut self) -> Option<std::process::ExitStatus> {
        if let Ok(Some(s)) = self.child.try_wait() {
            return Some(s);
        }
        // SAFETY: kill on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGINT) };
        let until = Instant::now() + self.grace;
        while Instant::now() < until {
            if let Ok(Some(s)) = self.child.try_wait() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        self.child.wait().ok()
    }
}

impl Drop for Reaped {
    fn drop(&mut self) {
        self.stop();
    }
}

fn spawn(exe: &Path, args: &[String], log: &Path, grace: Duration) -> anyhow::Result<Reaped> {
    let out = std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
    let err = out.try_clone()?;
    let child = Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .with_context(|| format!("starting {} {}", exe.display(), args.join(" ")))?;
    Ok(Reaped { child, grace })
}

/// The results client `affectrl session records ID`, its own process (so its memory is
/// not this one's sample log): a thread counts the lines it prints, the header aside.
fn results_client(
    exe: &Path,
    id: &str,
    grace: Duration,
    received: Arc<AtomicU64>,
) -> anyhow::Result<(Reaped, std::thread::JoinHandle<()>)> {
    let mut child = Command::new(exe)
        .args(["session", "records", id])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .with_context(|| format!("starting {} session records {id}", exe.display()))?;
    let stdout = child.stdout.take().context("the results client's output")?;
    let counter = std::thread::spawn(move || {
        use std::io::BufRead;
        let mut reader = std::io::BufReader::new(stdout);
        let mut line = String::new();
        let mut header = true;
        while reader.read_line(&mut line).is_ok_and(|n| n > 0) {
            if !std::mem::take(&mut header) {
                received.fetch_add(1, Ordering::Relaxed);
            }
            line.clear();
        }
    });
    Ok((Reaped { child, grace }, counter))
}

/// Run the soak; `progress` gets a line at every sample.
pub fn soak(opts: &SoakOptions, mut progress: impl FnMut(&str)) -> anyhow::Result<SoakReport> {
    if !opts.affect.is_live() {
        bail!(
            "bench soak --affect {}: a live source is needed (video:FILE, camera, images:DIR), the judged steps are paced as in a study",
            opts.affect
        );
    }
    if opts.minutes <= opts.warmup_minutes {
        bail!(
            "bench soak: --minutes {} must be longer than the warm-up {}",
            opts.minutes,
            opts.warmup_minutes
        );
    }
    let work = std::env::temp_dir().join(format!("affectrl-soak-{}", std::process::id()));
    std::fs::create_dir_all(&work).with_context(|| format!("creating {}", work.display()))?;
    let config = work.join("soak.toml");
    std::fs::write(
        &config,
        format!("[affect]\nsocial_step_s = {}\n", opts.social_step_s),
    )?;
    let id = ipc::new_session_id();
    let session = Session::new(&id)?;
    let grace = Duration::from_secs(20);
    let spec = opts.affect.to_string();
    let mut run = spawn(
        &opts.exe,
        &[
            "run".into(),
            "--config".into(),
            config.display().to_string(),
            "--setting".into(),
            "b".into(),
            "--runs".into(),
            "4000".into(),
            "--agents".into(),
            opts.agents.to_string(),
            "--affect".into(),
            spec.clone(),
            "--session".into(),
            id.clone(),
            "--out".into(),
            work.join("results").display().to_string(),
        ],
        &work.join("run.log"),
        grace,
    )?;
    let started = Instant::now();
    while !session.is_running() {
        if run.exited() || started.elapsed() > Duration::from_secs(120) {
            let log = std::fs::read_to_string(work.join("run.log")).unwrap_or_default();
            bail!(
                "bench soak: the session did not start; its log:\n{}",
                log.trim_end()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let mut viewer = spawn(
        &opts.exe,
        &[
            "view".into(),
            "--session".into(),
            id.clone(),
            "--frames".into(),
            "1000000000".into(),
            "--fps".into(),
            "5".into(),
        ],
        Path::new("/dev/null"),
        grace,
    )?;
    let received = Arc::new(AtomicU64::new(0));
    let (mut client, counter) = results_client(&opts.exe, &id, grace, received.clone())?;

    let t0 = Instant::now();
    let total = Duration::from_secs_f64(opts.minutes * 60.0);
    let swap_every = Duration::from_secs_f64(opts.swap_every_s);
    let sample_every = Duration::from_secs_f64(opts.sample_every_s);
    let mut next_swap = t0 + swap_every;
    let mut next_sample = t0;
    let mut replacements: Vec<Reaped> = Vec::new();
    let mut swaps = 0u64;
    let mut samples = Vec::new();
    let mut shm = Vec::new();
    let mut failure = None;
    while t0.elapsed() < total {
        if run.exited() {
            failure = Some("the session ended before the soak did");
            break;
        }
        if client.exited() {
            failure =
                Some("the results client (`affectrl session records`) ended before the soak did");
            break;
        }
        let now = Instant::now();
        if now >= next_swap {
            next_swap = now + swap_every;
            replacements.retain_mut(|r| !r.exited());
            replacements.push(spawn(
                &opts.exe,
                &[
                    "affect".into(),
                    "--session".into(),
                    id.clone(),
                    "--affect".into(),
                    spec.clone(),
                ],
                Path::new("/dev/null"),
                grace,
            )?);
            swaps += 1;
        }
        if now >= next_sample {
            next_sample = now + sample_every;
            let t_s = t0.elapsed().as_secs_f64();
            let mut procs: Vec<(String, u32)> = vec![
                ("launcher".into(), run.pid()),
                ("viewer".into(), viewer.pid()),
                ("results client".into(), client.pid()),
            ];
            // One affect process serves at a time: the newest replacement still
            // running, else the launcher's own. A replaced one still handing over is
            // not counted.
            let newest = replacements
                .iter_mut()
                .rev()
                .find_map(|r| (!r.exited()).then(|| r.pid()));
            for (pid, comm) in children_of(run.pid()) {
                if comm != "affect-proc" || newest.is_none() {
                    procs.push((comm, pid));
                }
            }
            if let Some(pid) = newest {
                procs.push(("affect-proc".into(), pid));
            }
            for (role, pid) in procs {
                if let Some((rss_kib, fds)) = read_proc(pid) {
                    samples.push(ProcSample {
                        t_s,
                        role,
                        pid,
                        rss_kib,
                        fds,
                    });
                }
            }
            let files = session.shm_files().len();
            shm.push((t_s, files));
            progress(&format!(
                "soak: {:.1} of {:.1} min, {swaps} swaps, {} records, {files} shm files",
                t_s / 60.0,
                opts.minutes,
                received.load(Ordering::Relaxed)
            ));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let client_status = client.stop();
    let _ = counter.join();
    viewer.stop();
    for r in &mut replacements {
        r.stop();
    }
    let status = run.stop();
    drop(replacements);
    // The processes remove the session's files as they end; give the last a moment.
    let until = Instant::now() + Duration::from_secs(10);
    while !session.shm_files().is_empty() && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(100));
    }
    let shm_left = session.shm_files().len();
    if let Some(why) = failure {
        let log = std::fs::read_to_string(work.join("run.log")).unwrap_or_default();
        bail!(
            "bench soak: {why} ({status:?}); its log:\n{}",
            log.trim_end()
        );
    }
    if !client_status.is_some_and(|s| s.success()) {
        bail!("bench soak: the results client (`affectrl session records {id}`) failed: {client_status:?}");
    }
    let _ = std::fs::remove_dir_all(&work);
    let warmup_s = opts.warmup_minutes * 60.0;
    Ok(SoakReport {
        minutes: opts.minutes,
        warmup_minutes: opts.warmup_minutes,
        agents: opts.agents,
        affect: spec,
        swaps,
        records_received: received.load(Ordering::Relaxed),
        growth: growth(&samples, warmup_s),
        samples,
        shm,
        shm_left,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_slope_is_the_growth_per_unit_and_zero_when_flat() {
        assert_eq!(slope(&[(0.0, 5.0), (1.0, 5.0), (2.0, 5.0)]), 0.0);
        assert!((slope(&[(0.0, 1.0), (1.0, 3.0), (2.0, 5.0)]) - 2.0).abs() < 1e-12);
        assert_eq!(slope(&[(0.0, 1.0)]), 0.0);
    }

    #[test]
    fn growth_counts_only_the_samples_after_the_warm_up() {
        let s = |t_s: f64, rss_kib: u64, fds: u64| ProcSample {
            t_s,
            role: "world-proc".into(),
            pid: 1,
            rss_kib,
            fds,
        };
        // Grows during the warm-up (to 60 s), flat after it.
        let samples = [
            s(0.0, 100, 5),
            s(30.0, 900, 9),
            s(60.0, 1000, 10),
            s(1800.0, 1000, 10),
            s(3600.0, 1000, 10),
        ];
        let g = growth(&samples, 60.0);
        assert_eq!(g.len(), 1);
        assert_eq!(g[0].samples, 3);
        assert_eq!(g[0].rss_kib_per_hour, 0.0);
        assert_eq!(g[0].fds_per_hour, 0.0);
        // 10 KiB more every half hour after it: 20 KiB an hour, 2 % of 1000 KiB.
        let samples = [s(60.0, 1000, 10), s(1860.0, 1010, 10), s(3660.0, 1020, 11)];
        let g = growth(&samples, 60.0);
        assert!((g[0].rss_kib_per_hour - 20.0).abs() < 1e-9, "{g:?}");
        assert!((g[0].rss_pct_per_hour - 2.0).abs() < 1e-9, "{g:?}");
        assert!(g[0].fds_per_hour > 0.0);
    }

    #[test]
    fn a_process_is_read_from_proc() {
        let (rss, fds) = read_proc(std::process::id()).expect("this process");
        assert!(rss > 0 && fds >= 3, "{rss} KiB, {fds} fds");
        assert!(read_proc(u32::MAX).is_none());
    }
}
