//! hil-tests of the iceoryx2 side of faults, on a real kernel CAN bus (vcan0): `pmc drive-sim`
//! plays the four drives, `pmc executor` (10 ms cell) streams to them, and the faults hit its
//! iceoryx2 peers, real processes:
//!
//! - the planner, `pmc publish --progress`, is SIGKILLed at a sweep of delays across its
//!   hand-off; its own progress lines tell where each kill landed (before the request was
//!   written, written but not sent, sent and waiting for the reply, after the reply);
//! - a telemetry consumer, `pmc monitor --plain`, is SIGSTOPped for longer than its buffer
//!   holds (1024 samples = 10.24 s at 10 ms), then SIGCONTed.
//!
//! This test process also subscribes to the telemetry and reads every sample: the ground truth
//! of what the executor published. Asserts content, order and counts, never wall-clock speed
//! (docs/hil.md); the delays of the sweep only place the kills, the phases are read from the
//! planner's output.
//!
//! ```sh
//! cargo test --test hil_ipc_faults --no-run
//! PMC_HIL_TARGETS=hil_ipc_faults hil-tests/run-hil.sh
//! ```

mod common;
use common::*;

use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader, Read};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use peppermill::{
    LookupTable, TELEMETRY_BUFFER_SAMPLES, TelemetrySubscriber, ipc_root_dir, write_file,
};

/// Ticks of one cycle of every table here: 20 samples 10 ms apart.
const CYCLE_TICKS: u64 = 20;
const PMC: &str = env!("CARGO_BIN_EXE_pmc");
const SAFETY: Duration = Duration::from_secs(60);

/// 20 samples 10 ms apart starting at rest at START, motor `j` swinging `amp (j + 1)` rad.
fn wave(table_id: u64, amp: f64) -> LookupTable {
    common::wave(table_id, START, amp, CYCLE_TICKS as usize)
}

fn save(dir: &Path, name: &str, table: &LookupTable) -> PathBuf {
    let p = dir.join(format!("{name}.pmct"));
    write_file(&p, table).unwrap();
    p
}

/// A child whose stdout and stderr lines are collected (with their arrival time) by threads;
/// killed when dropped.
struct Proc {
    child: Option<Child>,
    lines: Arc<Mutex<Vec<(Instant, String)>>>,
    readers: Vec<thread::JoinHandle<()>>,
}

impl Proc {
    fn spawn(cmd: &mut Command) -> Self {
        let mut child = cmd
            .current_dir(manifest())
            .env_remove("RUST_BACKTRACE")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("pmc runs");
        let lines = Arc::new(Mutex::new(Vec::new()));
        let mut readers = Vec::new();
        let out: Box<dyn Read + Send> = Box::new(child.stdout.take().unwrap());
        let err: Box<dyn Read + Send> = Box::new(child.stderr.take().unwrap());
        for stream in [out, err] {
            let lines = Arc::clone(&lines);
            readers.push(thread::spawn(move || {
                for line in BufReader::new(stream).lines().map_while(Result::ok) {
                    lines.lock().unwrap().push((Instant::now(), line));
                }
            }));
        }
        Self {
            child: Some(child),
            lines,
            readers,
        }
    }

    fn pid(&self) -> i32 {
        self.child.as_ref().unwrap().id() as i32
    }

    fn signal(&self, sig: libc::c_int) {
        // SAFETY: kill(2) on our own child's pid; it is not reaped yet, so the pid is its.
        let rc = unsafe { libc::kill(self.pid(), sig) };
        assert_eq!(rc, 0, "kill({}, {sig})", self.pid());
    }

    fn text(&self) -> Vec<String> {
        self.lines
            .lock()
            .unwrap()
            .iter()
            .map(|(_, l)| l.clone())
            .collect()
    }

    /// Waits for the end (at most `SAFETY`) and for the readers; the exit status and all lines.
    fn finish(mut self) -> (std::process::ExitStatus, Vec<String>) {
        let mut child = self.child.take().unwrap();
        let start = Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if start.elapsed() > SAFETY {
                let _ = child.kill();
                panic!(
                    "a child did not end within {SAFETY:?}; its output:\n{}",
                    self.text().join("\n")
                );
            }
            thread::sleep(Duration::from_millis(5));
        };
        for r in self.readers.drain(..) {
            r.join().unwrap();
        }
        (status, self.text())
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// `pmc drive-sim` at the table's start pose, killed when dropped.
fn drive_sim(cell: &Path, table: &Path) -> Proc {
    let p = Proc::spawn(
        Command::new(PMC)
            .args(["drive-sim", "--cell"])
            .arg(cell)
            .args(["--iface", IFACE, "--start-at-table"])
            .arg(table),
    );
    // Its boot-up goes out at once; the executor waits for heartbeats anyway.
    thread::sleep(Duration::from_millis(300));
    p
}

/// `pmc executor` streaming `table`; it runs until SIGTERM.
fn executor(cell: &Path, table: &Path) -> Proc {
    Proc::spawn(
        Command::new(PMC)
            .args(["executor", "--cell"])
            .arg(cell)
            .args(["--robot", "rt-config/pmc.toml", "--table"])
            .arg(table)
            .args(["--iface", IFACE]),
    )
}

fn publish_cmd(cell: &Path, table: &Path) -> Command {
    let mut cmd = Command::new(PMC);
    cmd.args(["publish", "--progress", "--timeout-ms", "5000", "--cell"])
        .arg(cell)
        .arg(table);
    cmd
}

/// One sample as the test's own subscriber saw it.
#[derive(Debug, Clone, Copy)]
struct Seen {
    at: Instant,
    tick: u64,
    table_id: u64,
    table_cycle: u64,
    deadline_misses: u64,
}

/// The test's own telemetry subscriber: reads every sample until stopped.
struct Reference {
    stop: Arc<AtomicBool>,
    count: Arc<std::sync::atomic::AtomicU64>,
    /// The table id of the newest sample.
    table: Arc<std::sync::atomic::AtomicU64>,
    thread: Option<thread::JoinHandle<(Vec<Seen>, u64)>>,
}

impl Reference {
    fn start() -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let count = Arc::new(std::sync::atomic::AtomicU64::new(0));
        let counter = Arc::clone(&count);
        let table = Arc::new(std::sync::atomic::AtomicU64::new(u64::MAX));
        let running = Arc::clone(&table);
        let (opened_tx, opened) = std::sync::mpsc::channel();
        let thread = thread::spawn(move || {
            let mut sub = TelemetrySubscriber::open(IFACE).expect("subscribe");
            let _ = opened_tx.send(());
            let mut seen = Vec::new();
            while !flag.load(Ordering::Relaxed) {
                while let Some(s) = sub.try_recv() {
                    seen.push(Seen {
                        at: Instant::now(),
                        tick: s.tick,
                        table_id: s.table_id,
                        table_cycle: s.table_cycle,
                        deadline_misses: s.deadline_misses,
                    });
                    counter.fetch_add(1, Ordering::Relaxed);
                    running.store(s.table_id, Ordering::Relaxed);
                }
                thread::sleep(Duration::from_millis(1));
            }
            (seen, sub.receive_errors())
        });
        // Its node exists before anyone takes a snapshot of the node directories.
        opened
            .recv_timeout(Duration::from_secs(10))
            .expect("the reference subscriber opens within 10 s");
        Self {
            stop,
            count,
            table,
            thread: Some(thread),
        }
    }

    /// Samples seen so far.
    fn count(&self) -> u64 {
        self.count.load(Ordering::Relaxed)
    }

    /// Waits until a sample shows `table_id` running, at most `limit`: an accepted table
    /// switches in at the running table's next cycle boundary, after the reply.
    fn wait_for_table(&self, table_id: u64, limit: Duration) -> bool {
        let start = Instant::now();
        while self.table.load(Ordering::Relaxed) != table_id {
            if start.elapsed() > limit {
                return false;
            }
            thread::sleep(Duration::from_millis(10));
        }
        true
    }

    fn finish(mut self) -> (Vec<Seen>, u64) {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

/// Every sample the reference got follows the previous one, or the gap is exactly the deadline
/// misses in between (the executor skips a missed tick, it publishes no sample for it): the
/// reference lost nothing. Returns the executor's deadline misses over the samples.
fn check_reference_complete(seen: &[Seen]) -> u64 {
    assert!(seen.len() > 100, "the reference saw {} samples", seen.len());
    for w in seen.windows(2) {
        let gap = w[1].tick - w[0].tick - 1;
        let missed = w[1].deadline_misses - w[0].deadline_misses;
        assert_eq!(gap, missed, "reference gap at tick {}: {w:?}", w[0].tick);
    }
    seen.last().unwrap().deadline_misses - seen[0].deadline_misses
}

/// Publishes until the executor is listening (it starts its services before the drives are
/// up, then needs the enable sequence); the final, successful output.
fn first_publish(cell: &Path, table: &Path) -> Vec<String> {
    let t0 = Instant::now();
    loop {
        thread::sleep(Duration::from_millis(300));
        let (status, lines) = Proc::spawn(&mut publish_cmd(cell, table)).finish();
        let all = lines.join("\n");
        if status.success() {
            return lines;
        }
        assert!(
            all.contains("no executor") || all.contains("rejected by the executor"),
            "{all}"
        );
        assert!(t0.elapsed() < SAFETY, "the executor never listened: {all}");
    }
}

/// `publish: +12.345 ms <what>` -> (ms, what).
fn progress(lines: &[String]) -> Vec<(f64, String)> {
    lines
        .iter()
        .filter_map(|l| l.strip_prefix("publish: +"))
        .filter_map(|l| {
            let (ms, what) = l.split_once(" ms ")?;
            Some((ms.parse().ok()?, what.to_string()))
        })
        .collect()
}

fn step_ms(p: &[(f64, String)], prefix: &str) -> Option<f64> {
    p.iter()
        .find(|(_, w)| w.starts_with(prefix))
        .map(|(t, _)| *t)
}

/// The count `N` before `what` in a planner's progress line `node ready (N dead nodes cleaned,
/// M failed, ...)`.
fn node_ready_count(line: &str, what: &str) -> Option<u64> {
    let (_, counts) = line.split_once("node ready (")?;
    counts
        .trim_end_matches(')')
        .split(", ")
        .find_map(|c| c.strip_suffix(what)?.trim().parse().ok())
}

/// Where a SIGKILL landed, from the planner's own progress lines.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Phase {
    /// Before the request was written to shared memory (start-up, node, service, client).
    BeforeWrite,
    /// Written, not (known to be) sent.
    WrittenNotSent,
    /// Sent, the reply not yet received: the executor holds the request.
    SentWaiting,
    /// The reply was received (the planner was printing or exiting).
    Replied,
    /// The planner ended by itself before the kill.
    Ended,
}

/// Node directories under the iceoryx2 root (one per living or stale node).
/// The node ids in iceoryx2's `nodes/`: its folders and its monitor files (`iox2_<id>.node_monitor*`,
/// which a node killed in creation may leave without a folder).
fn node_dirs() -> BTreeSet<String> {
    let dir = format!("{}nodes", ipc_root_dir());
    std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let id = match name.strip_prefix("iox2_") {
                Some(rest) => rest.split('.').next()?.to_string(),
                None => name,
            };
            (!id.is_empty() && id.bytes().all(|b| b.is_ascii_digit())).then_some(id)
        })
        .collect()
}

fn shm_files() -> BTreeSet<String> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("iox2_"))
        .collect()
}

/// The executor's summary line starting with `label` (after trimming).
fn summary<'a>(lines: &'a [String], label: &str) -> &'a str {
    lines
        .iter()
        .find_map(|l| l.trim().strip_prefix(label))
        .unwrap_or_else(|| panic!("no summary line {label:?} in:\n{}", lines.join("\n")))
        .trim()
}

/// The numbers of a summary line, in order.
fn numbers(s: &str) -> Vec<u64> {
    s.split(|c: char| !c.is_ascii_digit())
        .filter(|w| !w.is_empty())
        .map(|w| w.parse().unwrap())
        .collect()
}

/// Stops the executor with SIGTERM and checks it stopped in order, not on a fault.
fn stop_executor(exec: Proc) -> Vec<String> {
    exec.signal(libc::SIGTERM);
    let (status, lines) = exec.finish();
    eprintln!("--- executor ({status})\n{}", lines.join("\n"));
    assert!(status.success(), "executor: {status}");
    assert!(
        lines.iter().any(|l| l.contains("stopped: stop requested")),
        "the executor must have run until told to stop"
    );
    lines
}

/// The telemetry counters of the summary are consistent: one sample per cycle run, all of them
/// published, none dropped for a full queue, none failed. Returns (ticks, cycles run, misses).
fn check_telemetry_summary(lines: &[String]) -> (u64, u64, u64) {
    let ticks = numbers(summary(lines, "ticks"));
    let misses = numbers(summary(lines, "deadline misses"))[0];
    let tel = numbers(summary(lines, "telemetry"));
    let (queued, dropped, published, failed) = (tel[0], tel[1], tel[2], tel[3]);
    assert_eq!(dropped, 0, "telemetry dropped (the queue filled)");
    assert_eq!(failed, 0, "telemetry publish failures");
    assert_eq!(published, queued, "every queued sample published");
    assert_eq!(queued, ticks[1], "one sample per cycle run");
    assert_eq!(
        ticks[0],
        ticks[1] + misses,
        "ticks = cycles run + deadline misses"
    );
    (ticks[0], ticks[1], misses)
}

#[test]
#[ignore = "needs a CAN bus"]
fn a_planner_killed_anywhere_in_a_publish_changes_nothing_and_the_next_publish_is_accepted() {
    let bus = require_bus();
    let dir = TempDir::new("kill");
    let cell = cell_toml(&dir.0, &[]);
    let a = save(&dir.0, "a", &wave(0xA, 0.25));
    let _sim = drive_sim(&cell, &a);
    let exec = executor(&cell, &a);
    let first = first_publish(&cell, &save(&dir.0, "b0", &wave(0xB00, 0.1)));
    eprintln!("--- first publish\n{}", first.join("\n"));
    let reference = Reference::start();
    // One more uncut publish, with the reference subscribed: the profile of a whole hand-off.
    let spawned = Instant::now();
    let (status, lines) = Proc::spawn(&mut publish_cmd(
        &cell,
        &save(&dir.0, "b1", &wave(0xB01, 0.1)),
    ))
    .finish();
    let whole = spawned.elapsed();
    assert!(status.success(), "{}", lines.join("\n"));
    let p = progress(&lines);
    let sent_ms = step_ms(&p, "sent request").unwrap();
    let reply_ms = step_ms(&p, "reply to request").unwrap();
    eprintln!(
        "uncut publish: sent at +{sent_ms:.1} ms, reply at +{reply_ms:.1} ms of its run, {} ms \
         from spawn to exit",
        whole.as_millis()
    );
    let nodes_before = node_dirs();
    let shm_before = shm_files();

    // The sweep: kill at delays from 0 to 1.25 times a whole uncut publish, from the spawn
    // (process start-up included) to its exit; 48 kills, each of its own table id. A publish
    // waits for the executor's next cycle boundary (up to 200 ms here), so its length varies
    // and a sweep alone may miss a phase: three more kills are set off by the planner's own
    // progress lines, the moment it reports its node, its sent request and the reply.
    const KILLS: u64 = 48;
    const ON_STEP: [&str; 3] = ["node ready", "sent request", "reply to request"];
    let span = whole.mul_f64(1.25);
    let mut phases: BTreeMap<u64, (Duration, Phase, Vec<String>)> = BTreeMap::new();
    // Nodes other than the baseline's right after each kill: (table id, phase, node names).
    let mut nodes_seen: Vec<(u64, Phase, Vec<String>)> = Vec::new();
    for i in 0..KILLS + ON_STEP.len() as u64 {
        let id = 0xB10 + i;
        let path = save(&dir.0, &format!("k{i}"), &wave(id, 0.1));
        let mut planner = Proc::spawn(&mut publish_cmd(&cell, &path));
        let spawned = Instant::now();
        match ON_STEP.get((i as usize).wrapping_sub(KILLS as usize)) {
            None => thread::sleep(span.mul_f64(i as f64 / (KILLS - 1) as f64)),
            Some(step) => {
                while !progress(&planner.text())
                    .iter()
                    .any(|(_, w)| w.starts_with(step))
                    && planner
                        .child
                        .as_mut()
                        .unwrap()
                        .try_wait()
                        .unwrap()
                        .is_none()
                {
                    assert!(spawned.elapsed() < SAFETY, "no {step:?} line");
                    thread::sleep(Duration::from_micros(200));
                }
            }
        }
        let delay = spawned.elapsed();
        if planner
            .child
            .as_mut()
            .unwrap()
            .try_wait()
            .unwrap()
            .is_none()
        {
            planner.signal(libc::SIGKILL);
        }
        let (status, lines) = planner.finish();
        // It may also have ended between the look and the signal.
        let already = status.signal() != Some(libc::SIGKILL);
        if already {
            // Accepted, or refused as busy: a table a killed planner left is still pending.
            let busy = lines.iter().any(|l| l.contains("cannot switch tables now"));
            assert!(status.success() || busy, "{status}: {}", lines.join("\n"));
        }
        let p = progress(&lines);
        let has = |prefix: &str| step_ms(&p, prefix).is_some();
        let phase = if already {
            Phase::Ended
        } else if has("reply to request") {
            Phase::Replied
        } else if has("sent request") {
            Phase::SentWaiting
        } else if has("request written") {
            Phase::WrittenNotSent
        } else {
            Phase::BeforeWrite
        };
        phases.insert(id, (delay, phase, lines));
        let extra: Vec<String> = node_dirs().difference(&nodes_before).cloned().collect();
        if !extra.is_empty() {
            nodes_seen.push((id, phase, extra));
        }
    }
    // A moment for the executor to decide on a table a killed planner left with it (at the
    // running table's next cycle boundary, 20 ticks), then the next publish: accepted.
    thread::sleep(Duration::from_millis(1000));
    let last_id = 0xBFF;
    let (status, lines) = Proc::spawn(&mut publish_cmd(
        &cell,
        &save(&dir.0, "last", &wave(last_id, 0.1)),
    ))
    .finish();
    let last = lines.join("\n");
    eprintln!("--- the publish after the kills ({status})\n{last}");
    assert!(status.success(), "{last}");
    assert!(last.contains("accepted by the executor"), "{last}");
    // Accepted is not yet running: the switch waits for the running table's cycle boundary.
    // A fresh-clone CI run stopped the reference 0 ms after the reply, before the switch.
    let switched_in = reference.wait_for_table(last_id, Duration::from_secs(10));
    // The dead planners' nodes and shared memory are gone: what is left is what was there
    // after the uncut publish, the executor's (the last publish removed its own on exit).
    // The executor removes its side of a gone planner's connections at its next poll: allow
    // 2 s (200 periods) for the last one, then compare.
    let cleaned = Instant::now();
    while shm_files() != shm_before && cleaned.elapsed() < Duration::from_secs(2) {
        thread::sleep(Duration::from_millis(10));
    }
    let clean_ms = cleaned.elapsed().as_millis();
    let nodes_after = node_dirs();
    let shm_after = shm_files();
    let (seen, receive_errors) = reference.finish();
    let exec_lines = stop_executor(exec);
    eprintln!(
        "node ids: {} before the kills, {} after; /dev/shm iox2 files: {} and {} ({clean_ms} ms)",
        nodes_before.len(),
        nodes_after.len(),
        shm_before.len(),
        shm_after.len()
    );
    // What is left (docs/ipc.md, "What a killed planner can leave"):
    // - no dead planner's node: iceoryx2's clean-up and pmc's two passes (src/ipc/reap.rs:
    //   unfinished tags before it, abandoned node folders after it) remove every one, and the
    //   last publish's clean-up failed on none;
    // - a connection between the executor's port and a dead planner's that iceoryx2 0.10 did
    //   not remove (a few KiB each; docs/ipc.md says which go with the executor's node).
    //   Reported with their names; any other segment fails, and so do more than one per ten
    //   kills (1 to 13 were seen in 12,000 kills; the bound catches a leak per kill).
    let root = format!("{}nodes", ipc_root_dir());
    let files_of = |n: &String| -> Vec<String> {
        let mut files: Vec<String> = std::fs::read_dir(&root)
            .unwrap()
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|f| f.contains(n.as_str()))
            .collect();
        if let Ok(d) = std::fs::read_dir(format!("{root}/{n}")) {
            files.extend(
                d.filter_map(|e| e.ok())
                    .map(|e| format!("{n}/{}", e.file_name().to_string_lossy())),
            );
        }
        files
    };
    let tagged = |n: &String| {
        files_of(n)
            .iter()
            .any(|f| f.ends_with(".service_tag") || f.ends_with(".port_tag"))
    };
    let describe = |n: &String| {
        let killed: Vec<_> = nodes_seen
            .iter()
            .filter(|(_, _, v)| v.contains(n))
            .map(|(id, p, _)| format!("{id:#x} {p:?}"))
            .collect();
        format!(
            "{n}: files {:?}; present after kills {killed:?}",
            files_of(n)
        )
    };
    // What the planners' own clean-up reported on the way (those that got as far).
    let all_lines = || {
        phases
            .values()
            .flat_map(|(_, _, lines)| lines.iter())
            .chain(lines.iter())
    };
    let reaped: u64 = all_lines()
        .filter_map(|l| node_ready_count(l, "abandoned node folders removed"))
        .sum();
    let unfinished: u64 = all_lines()
        .filter_map(|l| node_ready_count(l, "unfinished tags removed"))
        .sum();
    eprintln!(
        "removed by the planners' clean-up: {reaped} abandoned node folders, {unfinished} \
         unfinished tags"
    );
    let left: Vec<String> = nodes_after.difference(&nodes_before).cloned().collect();
    let (tagged_left, untagged_left): (Vec<String>, Vec<String>) =
        left.iter().cloned().partition(tagged);
    assert!(
        left.is_empty(),
        "dead planners' nodes left ({} with a tag, {} without):\n{}",
        tagged_left.len(),
        untagged_left.len(),
        left.iter().map(describe).collect::<Vec<_>>().join("\n")
    );
    let failed_last = lines
        .iter()
        .find_map(|l| node_ready_count(l, "failed"))
        .unwrap_or_else(|| panic!("no node line in the last publish:\n{last}"));
    assert_eq!(
        failed_last, 0,
        "the last publish's clean-up failed:\n{last}"
    );
    // The executor's own segments (its ports' data, the services) all stay. A connection
    // segment joins two ports, the executor's and a planner's: one of the uncut publish just
    // before may still be there when `shm_before` is read and go with that planner (a fresh-clone
    // CI run of 2162585 saw exactly that pair go), so connections are not required to stay.
    let went: Vec<&String> = shm_before
        .difference(&shm_after)
        .filter(|n| !n.ends_with(".connection"))
        .collect();
    assert!(
        went.is_empty(),
        "the executor's shared memory went: {went:?}"
    );
    // The executor's port ids, from its data segments `iox2_<service hash>_<port id>.data`.
    let executor_ports: Vec<&str> = shm_before
        .iter()
        .filter_map(|n| n.strip_suffix(".data")?.rsplit('_').next())
        .collect();
    let stray: Vec<&String> = shm_after.difference(&shm_before).collect();
    eprintln!(
        "left by iceoryx2 0.10: {} connections of the executor's ports {executor_ports:?} to dead \
         planners {stray:?}",
        stray.len()
    );
    let foreign: Vec<&&String> = stray
        .iter()
        .filter(|n| !n.ends_with(".connection") || !executor_ports.iter().any(|p| n.contains(*p)))
        .collect();
    assert!(
        foreign.is_empty(),
        "segments left that are not the executor's connections: {foreign:?}"
    );
    let kills = phases.len();
    assert!(
        stray.len() * 10 <= kills,
        "{} connections left by {kills} kills: more than one per ten",
        stray.len()
    );

    // Where the kills landed.
    let mut count: BTreeMap<Phase, Vec<(u64, u128)>> = BTreeMap::new();
    for (id, (delay, phase, _)) in &phases {
        count
            .entry(*phase)
            .or_default()
            .push((*id, delay.as_millis()));
    }
    for (phase, v) in &count {
        eprintln!(
            "{phase:?}: {} kills, at {:?} ms after spawn",
            v.len(),
            v.iter().map(|(_, d)| *d).collect::<Vec<_>>()
        );
    }
    // Kills before the request, during it (the executor holds it), and after the reply.
    let n = |phases: &[Phase]| -> usize {
        phases
            .iter()
            .map(|p| count.get(p).map_or(0, Vec::len))
            .sum()
    };
    assert!(
        n(&[Phase::BeforeWrite]) >= 1,
        "no kill before the request: {count:?}"
    );
    assert!(
        n(&[Phase::SentWaiting]) >= 1,
        "no kill during the request: {count:?}"
    );
    assert!(
        n(&[Phase::Replied, Phase::Ended]) >= 1,
        "no kill after the reply: {count:?}"
    );

    // What the executor did with each table: switched in (whole), refused, or never saw it.
    let exec_text = exec_lines.join("\n");
    let switched: Vec<u64> = exec_lines
        .iter()
        .filter(|l| l.contains("switched in"))
        .filter_map(|l| l.split("(id 0x").nth(1))
        .filter_map(|r| u64::from_str_radix(r.split(')').next()?, 16).ok())
        .collect();
    let switched_set: BTreeSet<u64> = switched.iter().copied().collect();
    assert_eq!(
        switched.len(),
        switched_set.len(),
        "a table switched in twice"
    );
    for (id, (_, phase, lines)) in &phases {
        let mentioned = exec_text.contains(&format!("{id:#x}"));
        match phase {
            // Never written: the executor cannot have seen it.
            Phase::BeforeWrite => assert!(
                !mentioned,
                "table {id:#x}, killed before its request was written, reached the executor:\n{}",
                lines.join("\n")
            ),
            // Sent: the executor decided on the whole table.
            Phase::SentWaiting | Phase::Replied | Phase::Ended => assert!(
                mentioned,
                "table {id:#x} was sent ({phase:?}) but the executor never decided on it"
            ),
            Phase::WrittenNotSent => {}
        }
    }
    for l in exec_lines
        .iter()
        .filter(|l| l.contains("from the planner rejected"))
    {
        // Only "busy" may refuse a planner's table here: never a decode (CRC) failure.
        assert!(l.contains("cannot switch tables now"), "{l}");
    }
    // Telemetry: the executor ran on without a break, always with a table, and only ever with
    // the initial one or one that was switched in whole.
    let misses = check_reference_complete(&seen);
    assert_eq!(receive_errors, 0);
    let allowed: BTreeSet<u64> = switched_set.iter().copied().chain([0xA]).collect();
    for s in &seen {
        assert!(
            allowed.contains(&s.table_id),
            "tick {}: table {:#x} runs but was never switched in",
            s.tick,
            s.table_id
        );
    }
    assert!(
        seen.windows(2)
            .all(|w| { w[1].table_id != w[0].table_id || w[1].table_cycle >= w[0].table_cycle })
    );
    assert!(switched_in, "the last table never ran in 10 s");
    assert_eq!(
        seen.last().unwrap().table_id,
        last_id,
        "the last table runs"
    );
    let (ticks, run, total_misses) = check_telemetry_summary(&exec_lines);
    let tables = numbers(summary(&exec_lines, "tables"));
    assert_eq!(
        tables[0] as usize,
        switched.len(),
        "summary vs switch lines"
    );
    eprintln!(
        "bus {bus}: {} kills, {} tables switched in, {} refused; executor {ticks} ticks, {run} \
         run, {total_misses} deadline misses ({misses} while the reference watched, {} samples)",
        KILLS,
        tables[0],
        tables[1],
        seen.len()
    );
}

/// `cycle <n> ... | misses <m> | missed-samples <k> | ...` -> (n, m, k).
fn cycle_line(l: &str) -> Option<(u64, u64, u64)> {
    let rest = l.strip_prefix("cycle ")?;
    let n = rest.split(' ').next()?.parse().ok()?;
    let field = |name: &str| -> Option<u64> {
        rest.split(" | ")
            .find_map(|f| f.strip_prefix(name))?
            .trim()
            .parse()
            .ok()
    };
    Some((n, field("misses ")?, field("missed-samples ")?))
}

fn cycles_of(lines: &[(Instant, String)]) -> Vec<(Instant, u64, u64, u64)> {
    lines
        .iter()
        .filter_map(|(t, l)| cycle_line(l).map(|(n, m, k)| (*t, n, m, k)))
        .collect()
}

#[test]
#[ignore = "needs a CAN bus"]
fn a_stalled_monitor_slows_nothing_and_counts_what_it_missed() {
    let bus = require_bus();
    let dir = TempDir::new("stall");
    let cell = cell_toml(&dir.0, &[]);
    let a = save(&dir.0, "a", &wave(0xA, 0.25));
    let _sim = drive_sim(&cell, &a);
    let exec = executor(&cell, &a);
    let reference = Reference::start();
    let monitor = Proc::spawn(
        Command::new(PMC)
            .args(["monitor", "--plain", "--cell"])
            .arg(&cell),
    );
    let t0 = Instant::now();
    while cycles_of(&monitor.lines.lock().unwrap()).len() < 5 {
        assert!(t0.elapsed() < SAFETY, "the monitor printed no cycles");
        thread::sleep(Duration::from_millis(20));
    }
    // Stall it while the executor publishes 1.4 times what its buffer holds (counted by the
    // reference, so a slow guest that skips ticks still overflows the buffer).
    let stall_samples = TELEMETRY_BUFFER_SAMPLES as u64 * 14 / 10;
    monitor.signal(libc::SIGSTOP);
    let stopped_at = Instant::now();
    let before = cycles_of(&monitor.lines.lock().unwrap());
    let seen_at_stop = reference.count();
    while reference.count() - seen_at_stop < stall_samples {
        assert!(
            stopped_at.elapsed() < SAFETY,
            "the executor stopped publishing"
        );
        thread::sleep(Duration::from_millis(10));
    }
    let stall = stopped_at.elapsed();
    monitor.signal(libc::SIGCONT);
    let resumed_at = Instant::now();
    // Let it catch up and print a few cycles past the stall.
    let t0 = Instant::now();
    loop {
        let n = cycles_of(&monitor.lines.lock().unwrap())
            .iter()
            .filter(|c| c.0 > resumed_at)
            .count() as u64;
        if n > TELEMETRY_BUFFER_SAMPLES as u64 / CYCLE_TICKS + 5 {
            break;
        }
        assert!(t0.elapsed() < SAFETY, "the monitor did not resume");
        thread::sleep(Duration::from_millis(20));
    }
    thread::sleep(Duration::from_millis(200));
    let lines = monitor.lines.lock().unwrap().clone();
    drop(monitor);
    let (seen, receive_errors) = reference.finish();
    let exec_lines = stop_executor(exec);
    let (ticks, run, total_misses) = check_telemetry_summary(&exec_lines);
    let misses = check_reference_complete(&seen);
    assert_eq!(receive_errors, 0);

    // What the executor published while the monitor was stopped (the reference's samples).
    let in_stall: Vec<&Seen> = seen
        .iter()
        .filter(|s| s.at >= stopped_at && s.at <= resumed_at)
        .collect();
    let stall_misses = in_stall.last().unwrap().deadline_misses - in_stall[0].deadline_misses;
    let published_in_stall = in_stall.len() as u64;
    let of_a = |lo: u64, hi: u64| {
        seen.iter()
            .filter(move |s| s.table_id == 0xA && (lo..=hi).contains(&s.table_cycle))
    };
    // Ticks the executor skipped (no sample published) within cycles lo..=hi.
    let skips_in = |lo: u64, hi: u64| {
        let v: Vec<&Seen> = of_a(lo, hi).collect();
        v.last().unwrap().deadline_misses - v[0].deadline_misses
    };

    // Before the stop the monitor missed nothing (a gap in tick can only be the executor's own
    // skipped ticks).
    let cycles = cycles_of(&lines);
    let (_, c_before, _, k_before) = *before.last().unwrap();
    assert!(
        k_before <= total_misses,
        "missed {k_before} samples before the stall"
    );
    // After: the first cycle line with more missed samples is c_a, the cycle in progress when it
    // stopped; the next, c_b, is the cycle of its first sample after the gap; the cycles in
    // between it never saw and does not print.
    let after: Vec<_> = cycles.iter().filter(|c| c.1 > c_before).copied().collect();
    let first_gap = after
        .iter()
        .position(|c| c.3 > k_before)
        .expect("the monitor counted no missed samples after the stall");
    let (_, c_a, _, k_a) = after[first_gap];
    let lost = k_a - k_before;
    let c_b = after[first_gap + 1].1;
    assert!(c_b > c_a + 1, "no cycle skipped: {c_a} then {c_b}");
    let printed: BTreeSet<u64> = cycles.iter().map(|c| c.1).collect();
    for c in c_a + 1..c_b {
        assert!(
            !printed.contains(&c),
            "cycle {c} printed although never seen"
        );
    }
    // Ground truth from the reference: every sample of cycles c_a+1 ..= c_b-1 was lost, and at
    // most those of c_a ..= c_b; the count also holds ticks the executor skipped in the gap.
    let lower = of_a(c_a + 1, c_b - 1).count() as u64;
    let upper = of_a(c_a, c_b).count() as u64 + skips_in(c_before, c_b);
    let kept = published_in_stall.saturating_sub(lost);
    eprintln!(
        "bus {bus}: stall {:.2} s, {published_in_stall} samples published meanwhile, \
         {stall_misses} deadline misses in it; the monitor counted {lost} missed samples \
         (cycles {c_a} -> {c_b}, {} cycles unseen; ground truth {lower}..={upper}), kept \
         {kept}; executor {ticks} ticks, {run} run, {total_misses} misses ({misses} watched)",
        stall.as_secs_f64(),
        c_b - c_a - 1
    );
    assert!(
        lost >= lower,
        "counted {lost} < {lower} samples surely lost"
    );
    assert!(
        lost <= upper,
        "counted {lost} > {upper} samples at most lost"
    );
    // Safe overflow: it lost the oldest and kept the newest buffer-full (the reference's
    // timestamps place the stall's ends within about a cycle each).
    assert!(
        kept.abs_diff(TELEMETRY_BUFFER_SAMPLES as u64) <= 2 * CYCLE_TICKS + stall_misses,
        "{published_in_stall} published during the stall, {lost} lost: kept {kept}, buffer \
         {TELEMETRY_BUFFER_SAMPLES}"
    );
    // The stall cost the executor nothing: its telemetry queue never filled and no publish
    // failed (check_telemetry_summary); no deadline miss where the kernel is real-time
    // capable. Under UML (docs/hil.md) the misses are reported above, not asserted.
    if bus == "host" {
        assert_eq!(stall_misses, 0);
    }
}
