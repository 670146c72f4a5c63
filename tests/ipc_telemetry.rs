//! Telemetry between real processes: this test process publishes like the executor's telemetry
//! thread; children (re-execs of this binary, selected by test name and an environment
//! variable) subscribe, come and go, read slowly, or publish and get killed.
//!
//! Each test uses its own cell name. Waits have generous safety limits only to turn a hang into
//! a failure; nothing asserts a duration.

use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::thread;
use std::time::{Duration, Instant};

use peppermill::{
    TELEMETRY_BUFFER_SAMPLES, TELEMETRY_SCHEMA_VERSION, TelemetryPublisher, TelemetrySample,
    TelemetrySubscriber,
};

/// Set in a child: the cell to use.
const CHILD_CELL: &str = "PMC_IPC_TEST_CHILD_CELL";
/// Set in a child: how many samples to read before exiting.
const CHILD_COUNT: &str = "PMC_IPC_TEST_CHILD_COUNT";
const SAFETY: Duration = Duration::from_secs(60);

fn cell(tag: &str) -> String {
    format!("tm{}{tag}", std::process::id())
}

/// A sample whose every field follows from `tick`, so a reader can check it whole.
fn sample(tick: u64) -> TelemetrySample {
    let t = tick as f64;
    TelemetrySample {
        schema_version: TELEMETRY_SCHEMA_VERSION,
        flags: (tick % 16) as u32,
        tick,
        table_id: 0xfeed_0000 + tick / 100,
        table_cycle: tick / 500,
        t_cycle_s: (tick % 500) as f64 * 0.002,
        psi_set_rad: [t, t + 1.0, t + 2.0, t + 3.0],
        psi_dot_set_rad_s: [-t; 4],
        tau_ff_nm: [t * 1e-3; 4],
        psi_actual_rad: [t + 0.5; 4],
        tau_actual_nm: [t * 2e-3; 4],
        margin_nm: [3.8 - t * 1e-3; 4],
        peak_torque_nm: [3.8; 4],
        deadline_misses: tick / 1000,
        wake_latency_ns: tick * 7,
        frames_sent: tick * 9,
        frames_received: tick * 8,
        can_errors: 0,
        bad_frames: 0,
        telemetry_dropped: 0,
        drive_state: [(tick % 7) as u8; 4],
        tpdo_missing: [0; 4],
        method: 1,
        path_state: (tick % 7) as u8,
        table_kind: (tick % 2) as u8,
        reserved: [0; 5],
        frequency_hz: 1.0,
        speed_rate: 1.0 - (tick % 100) as f64 * 1e-3,
        speed_override: 0.5 + (tick % 50) as f64 * 1e-2,
        path_s: t * 1e-4,
    }
}

/// Kills the child when dropped, so a failing test leaves no process behind.
struct Reaper(Option<Child>);

impl Reaper {
    fn child(&mut self) -> &mut Child {
        self.0.as_mut().unwrap()
    }
}

impl Drop for Reaper {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

struct ChildIo {
    reaper: Reaper,
    stdout: BufReader<ChildStdout>,
    stdin: Option<ChildStdin>,
}

impl ChildIo {
    fn spawn(test: &str, cell: &str, count: usize) -> Self {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args([test, "--exact", "--nocapture", "--test-threads=1"])
            .env(CHILD_CELL, cell)
            .env(CHILD_COUNT, count.to_string())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let stdout = BufReader::new(child.stdout.take().unwrap());
        let stdin = child.stdin.take();
        Self {
            reaper: Reaper(Some(child)),
            stdout,
            stdin,
        }
    }

    /// The child's next line with the word `word`, without libtest's `test NAME ... ` prefix.
    fn line_with(&mut self, word: &str) -> String {
        let mut line = String::new();
        loop {
            line.clear();
            let n = self.stdout.read_line(&mut line).unwrap();
            assert!(n > 0, "the child ended before printing {word:?}");
            if let Some(at) = line.find(word) {
                return line[at..].trim_end().to_string();
            }
        }
    }
}

/// What a subscriber child reports: `received N first F last L gaps G`.
fn parse_report(line: &str) -> [u64; 4] {
    let w: Vec<&str> = line.split_whitespace().collect();
    assert_eq!(w.len(), 8, "{line}");
    [w[1], w[3], w[5], w[7]].map(|v| v.parse().unwrap())
}

/// Reads samples until `count` arrived (checking each whole, ticks increasing) or stdin closes
/// early; prints the report.
fn read_and_report(subscriber: &mut TelemetrySubscriber, count: usize) {
    let (mut n, mut first, mut last, mut gaps) = (0u64, None, None::<u64>, 0u64);
    let start = Instant::now();
    while (n as usize) < count && start.elapsed() < SAFETY {
        match subscriber.try_recv() {
            Some(s) => {
                assert_eq!(
                    s,
                    sample(s.tick),
                    "sample of tick {} arrived changed",
                    s.tick
                );
                if let Some(prev) = last {
                    assert!(s.tick > prev, "tick {} after {prev}", s.tick);
                    gaps += s.tick - prev - 1;
                }
                first.get_or_insert(s.tick);
                last = Some(s.tick);
                n += 1;
            }
            None => thread::sleep(Duration::from_micros(200)),
        }
    }
    assert_eq!(subscriber.schema_mismatches(), 0);
    println!(
        "received {n} first {} last {} gaps {gaps}",
        first.unwrap_or(0),
        last.unwrap_or(0)
    );
}

fn child_env() -> Option<(String, usize)> {
    let cell = std::env::var(CHILD_CELL).ok()?;
    let count = std::env::var(CHILD_COUNT).ok()?.parse().ok()?;
    Some((cell, count))
}

/// Child role: subscribe, read `count` samples, report, exit.
#[test]
fn child_subscriber() {
    let Some((cell, count)) = child_env() else {
        return;
    };
    let mut subscriber = TelemetrySubscriber::open(&cell).unwrap();
    println!("ready");
    read_and_report(&mut subscriber, count);
}

/// Child role: subscribe, then read nothing until a line arrives on stdin; then drain.
#[test]
fn child_slow_subscriber() {
    let Some((cell, count)) = child_env() else {
        return;
    };
    let mut subscriber = TelemetrySubscriber::open(&cell).unwrap();
    println!("ready");
    let mut line = String::new();
    std::io::stdin().read_line(&mut line).unwrap();
    read_and_report(&mut subscriber, count);
}

/// Child role: publish telemetry until killed.
#[test]
fn child_publisher_until_killed() {
    let Some((cell, _)) = child_env() else {
        return;
    };
    let publisher = TelemetryPublisher::open(&cell).unwrap();
    publisher.publish(&sample(0)).unwrap();
    println!("ready");
    thread::sleep(SAFETY);
}

/// Publishes ticks from `*tick` on, one about every 200 us, until `child` exits.
fn publish_until_exit(publisher: &TelemetryPublisher, tick: &mut u64, child: &mut Child) {
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        assert!(start.elapsed() < SAFETY, "the subscriber never finished");
        publisher.publish(&sample(*tick)).unwrap();
        *tick += 1;
        thread::sleep(Duration::from_micros(200));
    }
}

#[test]
fn subscribers_come_and_go_and_each_gets_whole_samples_in_order() {
    let cell = cell("cg");
    let publisher = TelemetryPublisher::open(&cell).unwrap();
    assert_eq!(publisher.service_name(), format!("pmc/{cell}/telemetry"));
    // Nobody listens yet: publishing goes nowhere and does not fail.
    assert_eq!(publisher.publish(&sample(0)), Ok(0));
    let mut tick = 1;
    for round in 0..2 {
        let mut child = ChildIo::spawn("child_subscriber", &cell, 300);
        child.line_with("ready");
        publish_until_exit(&publisher, &mut tick, child.reaper.child());
        let [n, first, last, gaps] = parse_report(&child.line_with("received"));
        assert_eq!(n, 300, "round {round}");
        // Nothing lost while the reader keeps up (its buffer holds 1024).
        assert_eq!((gaps, last - first + 1), (0, 300), "round {round}");
        assert!(child.reaper.child().wait().unwrap().success());
    }
    // The last subscriber has gone: publishing carries on.
    for _ in 0..10 {
        publisher.publish(&sample(tick)).unwrap();
        tick += 1;
    }
}

#[test]
fn a_subscriber_that_does_not_read_loses_the_oldest_and_never_blocks_the_publisher() {
    let cell = cell("slow");
    let publisher = TelemetryPublisher::open(&cell).unwrap();
    let mut child = ChildIo::spawn("child_slow_subscriber", &cell, TELEMETRY_BUFFER_SAMPLES);
    child.line_with("ready");
    // Five buffers' worth as fast as possible. With a blocking strategy this would hang at
    // sample 1024; with safe overflow every send succeeds and reaches the subscriber.
    let total = 5 * TELEMETRY_BUFFER_SAMPLES as u64;
    for tick in 0..total {
        assert_eq!(publisher.publish(&sample(tick)), Ok(1), "tick {tick}");
    }
    writeln!(child.stdin.take().unwrap(), "read").unwrap();
    let [n, first, last, gaps] = parse_report(&child.line_with("received"));
    // The newest buffer-full remains; the oldest were overwritten.
    assert_eq!(n, TELEMETRY_BUFFER_SAMPLES as u64);
    assert_eq!((first, last, gaps), (total - n, total - 1, 0));
    assert!(child.reaper.child().wait().unwrap().success());
}

#[test]
fn a_killed_publishers_resources_are_cleaned_up_and_a_new_publisher_starts() {
    let cell = cell("kill");
    let mut child = ChildIo::spawn("child_publisher_until_killed", &cell, 0);
    child.line_with("ready");
    // SIGKILL: its node, publisher and shared memory stay behind.
    child.reaper.child().kill().unwrap();
    child.reaper.child().wait().unwrap();
    // The service admits one publisher: opening one proves the dead one was removed (by this
    // open's cleanup, or by any other pmc process that started meanwhile).
    let publisher = TelemetryPublisher::open(&cell).unwrap();
    let cleanup = publisher.cleanup();
    println!("dead nodes removed at open: {cleanup:?}");
    let mut subscriber = TelemetrySubscriber::open(&cell).unwrap();
    assert_eq!(publisher.publish(&sample(5)), Ok(1));
    assert_eq!(subscriber.try_recv(), Some(sample(5)));
}
