//! A planner killed while iceoryx2 was creating one of its shared-memory segments leaves that
//! segment at size zero (created by shm_open, killed before ftruncate). iceoryx2-cal 0.10.0
//! waited for such a segment to grow, forever, and with it every later dead-node clean-up:
//! every new node of every pmc process on the machine hung (a CI run lost its whole hil stage
//! to it). pmc builds iceoryx2-cal with the fix (vendor/README.md); this test makes that state
//! for real and shows the next publish cleans the dead planner up and goes through. The hang
//! needs a process that may open a write-only file, root (as CI and the hil guest run); as
//! another user the open is refused at once and the test checks the clean-up only.
//!
//! Its own test binary with one test: it reads and changes /dev/shm, and no other test of this
//! package may create iceoryx2 segments meanwhile (cargo runs test binaries one at a time).

use std::collections::BTreeSet;
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant};

use peppermill::{
    LookupTable, Method, PlanRequest, PmcConfig, TableReply, TableServer, plan_adept, write_file,
};

const PMC: &str = env!("CARGO_BIN_EXE_pmc");
/// Only turns a hang into a failure; nothing here asserts a duration.
const SAFETY: Duration = Duration::from_secs(60);

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The iceoryx2 segments in /dev/shm.
fn segments() -> BTreeSet<String> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("iox2_"))
        .collect()
}

fn publish(table: &Path, cell_toml: &Path) -> Command {
    let mut cmd = Command::new(PMC);
    cmd.arg("publish")
        .arg(table)
        .arg("--cell")
        .arg(cell_toml)
        .arg("--robot")
        .arg(root().join("rt-config/pmc.toml"))
        .arg("--progress")
        .env_remove("RUST_BACKTRACE")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    cmd
}

/// Waits (at most `SAFETY`) for `child` to end; its output.
fn finish(mut child: std::process::Child, what: &str) -> Output {
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > SAFETY {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "{what} did not end within {SAFETY:?}:\n{}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        thread::sleep(Duration::from_millis(5));
    }
    child.wait_with_output().unwrap()
}

#[test]
fn a_dead_planners_zero_sized_segment_is_cleaned_up_and_the_next_publish_goes_through() {
    let cell = format!("z{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("pmc-ipc-{cell}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = PmcConfig::load(&root().join("rt-config/pmc.toml")).unwrap();
    let req = PlanRequest {
        freq_hz: 1.0,
        method: Method::Heuristic,
        samples: 600,
    };
    let plan = plan_adept(&cfg, req).unwrap();
    let table = LookupTable::from_plan(&plan, &cfg.robot, 0.01, 0x5e6).unwrap();
    let table_path = dir.join("t.pmct");
    write_file(&table_path, &table).unwrap();
    let cell_toml = dir.join("cell.toml");
    let text = std::fs::read_to_string(root().join("rt-config/cell.toml")).unwrap();
    std::fs::write(
        &cell_toml,
        text.replace("interface = \"vcan0\"", &format!("interface = \"{cell}\"")),
    )
    .unwrap();

    // This process plays the executor; a thread polls its server and reports each request's
    // table id; it answers only when told to (the first request is never answered), and ends
    // when `answer_tx` is dropped.
    let (request_tx, request_rx) = mpsc::channel::<u64>();
    let (answer_tx, answer_rx) = mpsc::channel::<()>();
    let (ready_tx, ready_rx) = mpsc::channel::<()>();
    let server_cell = cell.clone();
    let server = thread::spawn(move || {
        let mut server = TableServer::open(&server_cell).unwrap();
        ready_tx.send(()).unwrap();
        let mut answer = false;
        loop {
            match answer_rx.try_recv() {
                Ok(()) => answer = true,
                // The test is over: drop the server (its node goes with it).
                Err(mpsc::TryRecvError::Disconnected) => return,
                Err(mpsc::TryRecvError::Empty) => {}
            }
            if let Some((id, decoded)) = server.poll() {
                let table_id = decoded.unwrap().header().table_id;
                if answer {
                    server
                        .reply(id, TableReply::accepted(id, table_id))
                        .unwrap();
                }
                if request_tx.send(table_id).is_err() {
                    return;
                }
            }
            thread::sleep(Duration::from_millis(2));
        }
    });
    ready_rx.recv_timeout(SAFETY).expect("the server opens");

    // A planner that sends and is killed while it waits: it leaves its node, its client port,
    // its data segment and its two connections with the server.
    let before = segments();
    let mut planner = publish(&table_path, &cell_toml).spawn().unwrap();
    assert_eq!(request_rx.recv_timeout(SAFETY), Ok(0x5e6));
    planner.kill().unwrap();
    planner.wait().unwrap();
    let left: Vec<String> = segments()
        .difference(&before)
        .filter(|n| n.ends_with(".connection"))
        .cloned()
        .collect();
    assert_eq!(left.len(), 2, "the dead planner's connections: {left:?}");
    // What a kill between shm_open and ftruncate leaves: a segment of that name, size zero,
    // still in iceoryx2's creation mode (owner write only). A new file under the name: the
    // server keeps its mapping of the old one (truncating that would fault it).
    let zero = Path::new("/dev/shm").join(&left[0]);
    std::fs::remove_file(&zero).unwrap();
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o200)
        .open(&zero)
        .unwrap();
    assert_eq!(std::fs::metadata(&zero).unwrap().len(), 0);

    // The next planner: its node's clean-up meets the zero-sized segment.
    answer_tx.send(()).unwrap();
    let out = finish(
        publish(&table_path, &cell_toml).spawn().unwrap(),
        "the publish after the dead planner",
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert_eq!(request_rx.recv_timeout(SAFETY), Ok(0x5e6));
    assert!(stdout.contains("accepted by the executor"), "{stdout}");
    // The dead planner's node was removed, nothing failed, and its segments are gone.
    assert!(
        stderr.contains("node ready (1 dead nodes cleaned, 0 failed, "),
        "{stderr}"
    );
    for name in &left {
        assert!(
            !segments().contains(name),
            "{name} left behind: {:?}",
            segments()
        );
    }
    drop(answer_tx);
    server.join().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}
