//! Helpers of the cross-process fault campaign (`tests/fault_campaign.rs`): the release
//! binary's `machine` and `record` as child processes, a scripted socketcand peer, and the
//! reading of a recording (all its rotated files) with the checks of SPEC §8.1.

#![allow(dead_code)] // not every test binary uses every helper

pub mod peer;
pub mod rec;

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Wall clock [ns since the epoch] (the clock the recorder's log times and the machine's
/// frame stamps are on).
pub fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

pub fn excavlog() -> Command {
    Command::new(env!("CARGO_BIN_EXE_excavlog"))
}

/// Whether this process may run children under SCHED_FIFO (`chrt`, CAP_SYS_NICE).
pub fn fifo_permitted() -> bool {
    static PERMITTED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *PERMITTED.get_or_init(|| {
        let ok = Command::new("chrt")
            .args(["-f", "1", "true"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            eprintln!("note: SCHED_FIFO not permitted here; simulated machines run under the default scheduler");
        }
        ok
    })
}

/// `excavlog` under SCHED_FIFO at `priority` where permitted: the simulated machine's
/// half of a real-time trial judged against the simulation (`tests/recorder_e2e.rs`), so
/// that the other tests' work on the same 2 cores cannot starve it between its 1 ms
/// integration steps (a machine's ECUs are not shared with a test suite). The recorder
/// gets the same from its config ([`with_fifo`]).
pub fn excavlog_fifo(priority: u8) -> Command {
    if fifo_permitted() {
        let mut c = Command::new("chrt");
        c.args(["-f", &priority.to_string(), env!("CARGO_BIN_EXE_excavlog")]);
        c
    } else {
        excavlog()
    }
}

/// The recorder's real-time priority in the tests' trial configs (the machine's is one
/// below).
pub const RECORDER_FIFO: u8 = 50;

/// `text` (a trial config) with the recorder's loop under SCHED_FIFO at
/// [`RECORDER_FIFO`] where permitted, as on a machine.
pub fn with_fifo(text: &str) -> String {
    assert!(
        text.contains("fifo_priority = 0"),
        "the example trial changed"
    );
    if fifo_permitted() {
        text.replace(
            "fifo_priority = 0",
            &format!("fifo_priority = {RECORDER_FIFO}"),
        )
    } else {
        text.to_string()
    }
}

/// A trial configuration: the shipped example with `[log] rotate_s` set, written to `dir`.
/// The loop stays under the default scheduler: most campaign cases pit the recorder
/// against a scripted peer thread of this test process, and a recorder under SCHED_FIFO
/// judging the freshness of a peer under the default scheduler latched stale-gyro faults
/// the cases did not inject (2 of 84 cases in one full run).
pub fn trial_config(dir: &Path, rotate_s: f64) -> PathBuf {
    let text = include_str!("../../recorder/trials/sim-paper-b.toml");
    assert!(text.contains("rotate_s = 900"), "the example trial changed");
    let text = text.replace("rotate_s = 900", &format!("rotate_s = {rotate_s:?}"));
    let p = dir.join("trial.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// `excavlog machine --listen …` as a child process.
pub struct Machine {
    child: Child,
    pub addr: String,
    /// Wall time when its clock started (when it printed its address) [ns].
    pub start_wall: u64,
    stdout: Option<BufReader<ChildStdout>>,
}

impl Machine {
    /// Starts the machine on `listen` (e.g. `127.0.0.1:0`) with extra arguments, and waits
    /// for its address.
    pub fn spawn(listen: &str, config: &Path, args: &[String]) -> Machine {
        let mut child = excavlog()
            .args(["machine", "--listen", listen, "--config"])
            .arg(config)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let mut stdout = BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        stdout.read_line(&mut line).unwrap();
        let start_wall = wall_ns();
        let addr = line
            .split_whitespace()
            .find(|w| w.starts_with("127.0.0.1:"))
            .unwrap_or_else(|| panic!("machine: no address in {line:?}"))
            .to_string();
        Machine {
            child,
            addr,
            start_wall,
            stdout: Some(stdout),
        }
    }

    /// SIGKILL, and reap.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Waits for the end of its `--duration`; its last stdout line.
    pub fn wait(mut self) -> String {
        let mut rest = String::new();
        if let Some(mut s) = self.stdout.take() {
            let _ = s.read_to_string(&mut rest);
        }
        let _ = self.child.wait();
        rest
    }
}

impl Drop for Machine {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.kill();
        }
    }
}

/// `excavlog record` as a child process.
pub struct Recorder {
    pub child: Child,
    pub out: PathBuf,
    pub started: Instant,
    pub duration: f64,
}

/// What a recorder process left.
pub struct Finished {
    pub status: ExitStatus,
    pub stdout: String,
    pub stderr: String,
    /// The files it wrote, in order (`wrote …` lines).
    pub files: Vec<PathBuf>,
}

impl Finished {
    /// "max lateness X ms" of the summary [s].
    pub fn max_lateness(&self) -> Option<f64> {
        let s = self.stdout.split("max lateness ").nth(1)?;
        s.split_whitespace()
            .next()?
            .parse::<f64>()
            .ok()
            .map(|ms| ms * 1e-3)
    }
}

impl Recorder {
    pub fn spawn(bus: &str, config: &Path, out: &Path, duration: f64) -> Recorder {
        Self::spawn_with(bus, config, out, duration, Stdio::piped())
    }

    pub fn spawn_with(
        bus: &str,
        config: &Path,
        out: &Path,
        duration: f64,
        stderr: Stdio,
    ) -> Recorder {
        let child = excavlog()
            .args(["record", "--bus", bus, "--duration"])
            .arg(format!("{duration}"))
            .arg("--out")
            .arg(out)
            .arg("--config")
            .arg(config)
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .unwrap();
        Recorder {
            child,
            out: out.to_path_buf(),
            started: Instant::now(),
            duration,
        }
    }

    /// Waits for the process (killing it when it is far past its duration).
    pub fn finish(mut self) -> Finished {
        let limit = Duration::from_secs_f64(self.duration + 20.0);
        while self.child.try_wait().unwrap().is_none() {
            if self.started.elapsed() > limit {
                let _ = self.child.kill();
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let out = self.child.wait_with_output().unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        let files = stdout
            .lines()
            .filter_map(|l| l.strip_prefix("wrote "))
            .map(PathBuf::from)
            .collect();
        Finished {
            status: out.status,
            stdout,
            stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
            files,
        }
    }
}

/// A free TCP port on loopback (bound then released).
pub fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}
