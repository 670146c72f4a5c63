//! The control service between real processes: this test process plays the executor (a
//! `ControlServer` relaying to a control mailbox) and its RT thread (the mailbox's
//! `ControlReceiver`), and runs the real `pmc ctl` as a child.
//!
//! Each test uses its own cell name (pid and tag), so tests and concurrent runs never share a
//! service. Waits have generous safety limits only to turn a hang into a failure; nothing here
//! asserts a duration.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::thread;
use std::time::{Duration, Instant};

use peppermill::{
    ControlAnswer, ControlCommand, ControlEvent, ControlOutcome, ControlReceiver, ControlServer,
    TelemetrySample, control_mailbox,
};

const PMC: &str = env!("CARGO_BIN_EXE_pmc");
const SAFETY: Duration = Duration::from_secs(60);

/// A cell name of at most 15 bytes (it is a CAN interface name).
fn cell(tag: &str) -> String {
    format!("c{}{tag}", std::process::id())
}

fn ctl(cell: &str, args: &[&str]) -> Command {
    let mut cmd = Command::new(PMC);
    cmd.args(["ctl", "--iface", cell])
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    cmd
}

fn text(out: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// What the executor's telemetry showed last: the state a reply carries.
fn state() -> TelemetrySample {
    TelemetrySample {
        tick: 4242,
        path_state: pmc_proto::telemetry::PATH_OVERRIDE_RAMP,
        speed_rate: 0.75,
        speed_override: 0.5,
        ..TelemetrySample::default()
    }
}

/// Runs `cmd` to its end while this process serves the control service like the executor's
/// non-RT thread (every 2 ms) and, when `rt` is given, plays the RT thread: each command it
/// takes goes to `rt`, whose outcome is reported. Returns the child's output, the commands the
/// RT thread took and the server's events.
fn serve(
    server: &mut ControlServer,
    mut cmd: Command,
    mut rt: Option<&mut dyn FnMut(ControlCommand) -> ControlOutcome>,
) -> (Output, Vec<ControlCommand>, Vec<ControlEvent>) {
    let (mut sender, mut receiver): (_, ControlReceiver) = control_mailbox();
    let mut child = cmd.spawn().unwrap();
    let start = Instant::now();
    let mut taken = Vec::new();
    let mut events = Vec::new();
    let sample = state();
    loop {
        if let Some(rt) = rt.as_deref_mut() {
            if let Some((seq, command)) = receiver.poll() {
                taken.push(command);
                receiver.report(seq, rt(command));
            }
        }
        let now_ns = start.elapsed().as_nanos() as u64;
        server.serve(&mut sender, now_ns, true, Some(&sample), |e| {
            events.push(e.clone())
        });
        if child.try_wait().unwrap().is_some() {
            break;
        }
        assert!(start.elapsed() < SAFETY, "pmc ctl did not end");
        thread::sleep(Duration::from_millis(2));
    }
    // Whatever the RT role did, nothing is left in the mailbox for a later tick.
    assert_eq!(receiver.poll(), None, "a command was left in the mailbox");
    assert_eq!(server.pending(), 0);
    (child.wait_with_output().unwrap(), taken, events)
}

#[test]
fn an_accepted_override_reaches_the_rt_thread_with_its_k_and_exits_zero() {
    let name = cell("ok");
    let mut server = ControlServer::open(&name).unwrap();
    let mut rt = |_| ControlOutcome::Accepted;
    let (out, taken, events) = serve(&mut server, ctl(&name, &["override", "0.5"]), Some(&mut rt));
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert_eq!(taken, [ControlCommand::Override(0.5)]);
    assert_eq!(
        stdout,
        format!(
            "pmc/{name}/control: override 0.5: accepted (tick 4242: override ramp, rate 0.75, \
             override 0.5)\n"
        )
    );
    assert_eq!(stderr, "");
    let [
        ControlEvent::Answered {
            command,
            answer,
            delivered,
            sender_pid,
            ..
        },
    ] = events.as_slice()
    else {
        panic!("{events:?}");
    };
    assert_eq!(*command, Some(ControlCommand::Override(0.5)));
    assert_eq!(*answer, ControlAnswer::Outcome(ControlOutcome::Accepted));
    assert_eq!(*delivered, Ok(()));
    assert_ne!(*sender_pid, 0);
    assert!(
        events[0]
            .to_string()
            .starts_with("override 0.5 (request 0x")
            && events[0].to_string().ends_with(") accepted"),
        "{}",
        events[0]
    );
}

#[test]
fn every_command_crosses_and_one_named_by_a_cell_file_too() {
    let name = cell("all");
    let mut server = ControlServer::open(&name).unwrap();
    for (args, expected) in [
        (&["stop"][..], ControlCommand::Stop),
        (&["resume"][..], ControlCommand::Resume),
        (&["stop-at-cycle-end"][..], ControlCommand::StopAtCycleEnd),
        (&["override", "0.01"][..], ControlCommand::Override(0.01)),
        (&["override", "1"][..], ControlCommand::Override(1.0)),
    ] {
        let mut rt = |_| ControlOutcome::Accepted;
        let (out, taken, _) = serve(&mut server, ctl(&name, args), Some(&mut rt));
        let (stdout, stderr) = text(&out);
        assert!(out.status.success(), "{args:?}: {stdout}\n{stderr}");
        assert_eq!(taken.len(), 1, "{args:?}");
        match (taken[0], expected) {
            // K crosses the mailbox as an f32, kept within [0.01, 1].
            (ControlCommand::Override(got), ControlCommand::Override(k)) => {
                assert!(
                    (0.01..=1.0).contains(&got) && (got - k).abs() < 1e-7,
                    "{got}"
                )
            }
            (got, want) => assert_eq!(got, want),
        }
        assert!(stdout.contains(": accepted (tick 4242"), "{stdout}");
    }
    // The cell named by a cell file's can.interface, as pmc publish finds it.
    let dir = Scratch::new(&name);
    let cell_toml = dir.cell_file(&name);
    let mut cmd = Command::new(PMC);
    cmd.arg("ctl")
        .arg("--cell")
        .arg(&cell_toml)
        .arg("stop")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut rt = |_| ControlOutcome::Accepted;
    let (out, taken, _) = serve(&mut server, cmd, Some(&mut rt));
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert_eq!(taken, [ControlCommand::Stop]);
    assert!(
        stdout.starts_with(&format!("pmc/{name}/control: stop: accepted")),
        "{stdout}"
    );
}

#[test]
fn a_refused_outcome_exits_one_with_the_reason() {
    let name = cell("no");
    let mut server = ControlServer::open(&name).unwrap();
    let mut rt = |_| ControlOutcome::NotStopped;
    let (out, taken, events) = serve(&mut server, ctl(&name, &["resume"]), Some(&mut rt));
    let (stdout, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(1), "{stdout}\n{stderr}");
    assert_eq!(taken, [ControlCommand::Resume]);
    let reason = "refused: the cell is not stopped, nothing to resume";
    assert!(
        stdout.starts_with(&format!("pmc/{name}/control: resume: {reason} (tick 4242")),
        "{stdout}"
    );
    assert_eq!(
        stderr,
        format!("Error: resume not accepted by the executor (outcome code 6): {reason}\n")
    );
    assert!(events[0].to_string().ends_with(reason), "{}", events[0]);
}

#[test]
fn an_override_outside_the_range_or_not_a_number_is_refused_before_the_rt_thread() {
    let name = cell("k");
    let mut server = ControlServer::open(&name).unwrap();
    for (k, reason) in [
        ("1.5", "refused: override K = 1.5 is outside [0.01, 1]"),
        ("NaN", "refused: override K = NaN is not a finite number"),
        ("-0.5", "refused: override K = -0.5 is outside [0.01, 1]"),
        ("0.001", "refused: override K = 0.001 is outside [0.01, 1]"),
    ] {
        let mut rt = |c| panic!("{c:?} reached the RT thread");
        let (out, taken, events) = serve(&mut server, ctl(&name, &["override", k]), Some(&mut rt));
        let (stdout, stderr) = text(&out);
        assert_eq!(out.status.code(), Some(1), "K {k}: {stdout}\n{stderr}");
        assert!(taken.is_empty());
        assert!(
            stdout.starts_with(&format!("pmc/{name}/control: override {k}: {reason}")),
            "{stdout}"
        );
        assert!(
            stderr.contains(&format!("(outcome code 4): {reason}")),
            "{stderr}"
        );
        assert_eq!(events.len(), 1, "{events:?}");
        assert!(events[0].to_string().contains(reason), "{}", events[0]);
    }
}

#[test]
fn a_loop_that_does_not_decide_is_reported_after_one_second_and_the_command_withdrawn() {
    let name = cell("late");
    let mut server = ControlServer::open(&name).unwrap();
    // No RT role: the loop never takes the command (as before cycle.rs acts on commands).
    let (out, taken, events) = serve(&mut server, ctl(&name, &["stop"]), None);
    let (stdout, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(1), "{stdout}\n{stderr}");
    assert!(taken.is_empty());
    let reason = "not answered: the RT loop did not answer in 1 s; the command was withdrawn \
                  and will not be acted on";
    assert!(
        stdout.starts_with(&format!("pmc/{name}/control: stop: {reason}")),
        "{stdout}"
    );
    assert!(stderr.contains("(outcome code 103)"), "{stderr}");
    assert!(events[0].to_string().ends_with(reason), "{}", events[0]);
}

#[test]
fn without_an_executor_ctl_exits_two_naming_the_service() {
    let name = cell("none");
    let out = ctl(&name, &["stop"]).output().unwrap();
    let (stdout, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(2), "{stdout}\n{stderr}");
    assert_eq!(stdout, "");
    assert!(
        stderr.starts_with(&format!(
            "Error: no executor is listening on service pmc/{name}/control"
        )),
        "{stderr}"
    );
    // Usage errors exit 2 too (clap's).
    let out = ctl(&name, &["override", "fast"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2), "{:?}", text(&out));
    assert!(text(&out).1.contains("invalid value 'fast' for '<K>'"));
    let out = ctl(&name, &["--iface", "a/b", "stop"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2), "{:?}", text(&out));
}

#[test]
fn a_second_executor_for_the_same_cell_is_refused() {
    let name = cell("two");
    let _first = ControlServer::open(&name).unwrap();
    let e = ControlServer::open(&name).unwrap_err();
    assert!(
        e.to_string()
            .contains("(another executor already serves this cell)"),
        "{e}"
    );
}

/// A scratch directory with a cell file naming `cell`.
struct Scratch(PathBuf);

impl Scratch {
    fn new(tag: &str) -> Self {
        let d = std::env::temp_dir().join(format!("pmc-ctl-{tag}"));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Self(d)
    }

    fn cell_file(&self, cell: &str) -> PathBuf {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(root.join("rt-config/cell.toml")).unwrap();
        let path = self.0.join("cell.toml");
        std::fs::write(
            &path,
            text.replace("interface = \"vcan0\"", &format!("interface = \"{cell}\"")),
        )
        .unwrap();
        path
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
