//! Who may command the robot (docs/ipc.md, "Permissions"): only the cell's user, the owner of
//! the iceoryx2 root directory, may publish tables or connect to the executor.
//!
//! This test process is the cell's executor (a `TableServer` and a `TelemetryPublisher`, as
//! root: tests run as root here and in CI). A second user, `pmc-intruder`, is created if absent
//! (`useradd --system`, no home, no login shell; kept afterwards, it owns no file) and runs the
//! real `pmc publish` and `pmc monitor` through `setpriv`: both are refused with the reason, and
//! no request reaches the server. Then a re-exec of this binary as that user bypasses pmc's own
//! check and talks to iceoryx2 and to the shared memory directly: the kernel refuses it too.
//! Finally the cell's user publishes the same table and it is accepted. The control service
//! (`pmc ctl`) is held to the same rule: the intruder's command is refused before it is sent,
//! the cell's user's is accepted.
//!
//! Needs root (to create the user and to switch to it); fails loudly otherwise. Leaves no file
//! behind: the scratch directory is removed, and the intruder never gets to create anything in
//! `/tmp/iceoryx2/` or `/dev/shm`.

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::Mutex;
use std::thread;
use std::time::{Duration, Instant};

use peppermill::{
    ControlCommand, ControlOutcome, ControlServer, LookupTable, PmcConfig, TableHeader,
    TableMethod, TableRecord, TableReply, TableServer, TelemetryPublisher, control_mailbox,
    ipc_root_dir, write_file,
};

const PMC: &str = env!("CARGO_BIN_EXE_pmc");
const INTRUDER: &str = "pmc-intruder";
/// Set in a child re-exec of this binary (run as the intruder): shared-memory files to try.
const CHILD_SHM: &str = "PMC_PERM_TEST_CHILD_SHM";
const SAFETY: Duration = Duration::from_secs(60);

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Fails loudly unless this runs as root: the test needs a second user.
fn require_root() {
    // SAFETY: geteuid cannot fail and touches no memory.
    let euid = unsafe { libc::geteuid() };
    assert_eq!(
        euid, 0,
        "tests/ipc_permissions.rs creates a second user and runs pmc as it: run the tests as \
         root (as CI does)"
    );
}

/// Creates the user `pmc-intruder` unless it exists; its uid.
fn intruder_uid() -> u32 {
    static LOCK: Mutex<()> = Mutex::new(());
    let _guard = LOCK.lock().unwrap();
    let id = || Command::new("id").args(["-u", INTRUDER]).output().unwrap();
    let mut out = id();
    if !out.status.success() {
        let status = Command::new("useradd")
            .args(["--system", "--no-create-home", "--user-group"])
            .args(["--shell", "/usr/sbin/nologin", INTRUDER])
            .status()
            .expect("useradd runs (Debian package passwd)");
        assert!(status.success(), "useradd {INTRUDER}: {status}");
        out = id();
    }
    let uid: u32 = String::from_utf8_lossy(&out.stdout).trim().parse().unwrap();
    assert_ne!(uid, 0);
    uid
}

/// `cmd` run as the intruder: its uid, its own group, no supplementary groups.
fn as_intruder(program: &str) -> Command {
    let mut cmd = Command::new("setpriv");
    cmd.args([
        "--reuid",
        INTRUDER,
        "--regid",
        INTRUDER,
        "--clear-groups",
        "--",
        program,
    ]);
    cmd
}

/// A scratch directory everyone may read (the intruder reads the files in it).
struct Scratch(PathBuf);

impl Scratch {
    fn new(tag: &str) -> Self {
        let d = std::env::temp_dir().join(format!("pmc-perm-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o755)).unwrap();
        Self(d)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A cell name of at most 15 bytes (it is the CAN interface of the cell file).
fn cell(tag: &str) -> String {
    format!("p{}{tag}", std::process::id())
}

/// 20 samples 10 ms apart, at rest at its start, for the shipped model.
fn table() -> LookupTable {
    let robot = PmcConfig::load(&root().join("rt-config/pmc.toml")).unwrap();
    let (h, n) = (0.01, 20);
    let w = std::f64::consts::TAU / (n as f64 * h);
    let records = (0..n)
        .map(|k| {
            let t = k as f64 * h;
            let mut r = TableRecord {
                t_s: t,
                psi: [10.0, -10.0, 200.0, 20.0],
                psi_dot: [0.0; 4],
                tau_ff: [0.2; 4],
            };
            for j in 0..4 {
                r.psi[j] += 0.1 * (1.0 - (w * t).cos());
                r.psi_dot[j] = 0.1 * w * (w * t).sin();
            }
            r
        })
        .collect();
    let header = TableHeader {
        method: TableMethod::Heuristic,
        model_hash: robot.robot.model_hash(),
        frequency_hz: 1.0 / (n as f64 * h),
        cycle_time_s: n as f64 * h,
        sample_period_s: h,
        table_id: 0x5EC0_0001,
    };
    LookupTable::new(header, records).unwrap()
}

/// The table, the cell file (interface = `cell`) and the robot file, readable by everyone.
fn files(dir: &Path, cell: &str) -> (PathBuf, PathBuf, PathBuf) {
    let table_path = dir.join("t.pmct");
    write_file(&table_path, &table()).unwrap();
    let text = std::fs::read_to_string(root().join("rt-config/cell.toml")).unwrap();
    let cell_path = dir.join("cell.toml");
    std::fs::write(
        &cell_path,
        text.replace("interface = \"vcan0\"", &format!("interface = \"{cell}\"")),
    )
    .unwrap();
    let robot_path = dir.join("pmc.toml");
    std::fs::copy(root().join("rt-config/pmc.toml"), &robot_path).unwrap();
    for p in [&table_path, &cell_path, &robot_path] {
        std::fs::set_permissions(p, std::fs::Permissions::from_mode(0o644)).unwrap();
    }
    (table_path, cell_path, robot_path)
}

fn publish_args(cmd: &mut Command, table: &Path, cell: &Path, robot: &Path, dir: &Path) {
    cmd.arg("publish")
        .arg(table)
        .arg("--cell")
        .arg(cell)
        .arg("--robot")
        .arg(robot)
        .args(["--timeout-ms", "5000"])
        .current_dir(dir)
        .env_remove("RUST_BACKTRACE")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Runs `cmd` to its end while polling `server` like the executor: nothing may arrive.
fn run_unserved(server: &mut TableServer, cmd: &mut Command) -> Output {
    let mut child = cmd.spawn().unwrap();
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        assert!(server.poll().is_none(), "a request reached the executor");
        assert!(start.elapsed() < SAFETY, "the child did not end");
        thread::sleep(Duration::from_millis(1));
    }
    assert!(server.poll().is_none(), "a request reached the executor");
    assert_eq!(server.pending(), 0);
    child.wait_with_output().unwrap()
}

/// The refusal names the directory, its owner (the cell's user, root here), the intruder and
/// the rule.
fn assert_refused_with_reason(out: &Output, uid: u32, what: &str) {
    let t = text(out);
    eprintln!("--- {what} as {INTRUDER} ({})\n{t}", out.status);
    assert!(!out.status.success(), "{what} as {INTRUDER} must fail: {t}");
    let dir = ipc_root_dir();
    for needle in [
        "permission denied".to_string(),
        format!("the iceoryx2 directory {dir} belongs to user root (uid 0), the cell's user"),
        format!("this process runs as user {INTRUDER} (uid {uid})"),
        "only the cell's user may publish tables or connect to the executor".to_string(),
    ] {
        assert!(t.contains(&needle), "{what}: no {needle:?} in:\n{t}");
    }
    assert!(!t.contains("panicked"), "{t}");
}

/// Regular files in /dev/shm owned by root with mode 0600 (iceoryx2's segments).
fn owner_only_shm() -> Vec<PathBuf> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with("iox2_"))
        .filter(|e| {
            e.metadata()
                .is_ok_and(|m| m.is_file() && m.uid() == 0 && m.mode() & 0o777 == 0o600)
        })
        .map(|e| e.path())
        .collect()
}

#[test]
fn another_user_is_refused_and_the_cells_user_is_accepted() {
    require_root();
    let uid = intruder_uid();
    let name = cell("pub");
    let scratch = Scratch::new("pub");
    let (table_path, cell_path, robot_path) = files(&scratch.0, &name);
    let shm_before = owner_only_shm();
    let mut server = TableServer::open(&name).unwrap();
    let _telemetry = TelemetryPublisher::open(&name).unwrap();
    let shm_ours: Vec<PathBuf> = owner_only_shm()
        .into_iter()
        .filter(|p| !shm_before.contains(p))
        .collect();
    assert!(!shm_ours.is_empty(), "the services made no shared memory");

    // 1. pmc publish as another user: refused, with the reason; nothing reaches the server.
    let mut cmd = as_intruder(PMC);
    publish_args(&mut cmd, &table_path, &cell_path, &robot_path, &scratch.0);
    let out = run_unserved(&mut server, &mut cmd);
    assert_refused_with_reason(&out, uid, "pmc publish");
    assert!(!text(&out).contains("accepted"), "{}", text(&out));

    // 2. pmc monitor (a telemetry subscriber) as another user: refused the same way.
    let mut cmd = as_intruder(PMC);
    cmd.args(["monitor", "--plain", "--cycles", "1", "--cell"])
        .arg(&cell_path)
        .current_dir(&scratch.0)
        .env_remove("RUST_BACKTRACE")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let out = run_unserved(&mut server, &mut cmd);
    assert_refused_with_reason(&out, uid, "pmc monitor");

    // 3. Without pmc's check: iceoryx2 and the kernel refuse that user as well.
    let exe = std::env::current_exe().unwrap();
    let list = shm_ours
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(":");
    let mut cmd = as_intruder(&exe.display().to_string());
    cmd.args([
        "child_bypasses_pmcs_check",
        "--exact",
        "--nocapture",
        "--test-threads=1",
    ])
    .env(CHILD_SHM, &list)
    .current_dir(&scratch.0)
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    let out = run_unserved(&mut server, &mut cmd);
    let t = text(&out);
    eprintln!(
        "--- raw iceoryx2 client as {INTRUDER} ({})\n{t}",
        out.status
    );
    assert!(out.status.success(), "the bypassing child failed:\n{t}");
    assert!(t.contains("node refused:"), "{t}");
    assert!(
        t.contains("services directory refused: PermissionDenied"),
        "{t}"
    );
    let denied = t.matches("shm refused: PermissionDenied").count();
    // Segments of other tests running at the same time may vanish (NotFound); ours stay.
    assert!(denied >= 1, "{t}");
    assert!(!t.contains("OPENED"), "{t}");

    // 4. The cell's user: the same table is accepted.
    let mut cmd = Command::new(PMC);
    publish_args(&mut cmd, &table_path, &cell_path, &robot_path, &scratch.0);
    let mut child = cmd.spawn().unwrap();
    let start = Instant::now();
    let (id, decoded) = loop {
        if let Some(r) = server.poll() {
            break r;
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "publish ended unserved"
        );
        assert!(start.elapsed() < SAFETY, "no request arrived");
        thread::sleep(Duration::from_millis(1));
    };
    let received = decoded.unwrap();
    assert_eq!(received, table());
    server
        .reply(id, TableReply::accepted(id, received.header().table_id))
        .unwrap();
    let out = child.wait_with_output().unwrap();
    let t = text(&out);
    assert!(out.status.success(), "{t}");
    assert!(
        t.contains(&format!(
            "pmc/{name}/table: table 0x000000005ec00001 from {} accepted by the executor",
            table_path.display()
        )),
        "{t}"
    );
}

#[test]
fn another_user_cannot_send_control_commands_and_the_cells_user_can() {
    require_root();
    let uid = intruder_uid();
    let name = cell("ctl");
    let scratch = Scratch::new("ctl");
    let (_, cell_path, _) = files(&scratch.0, &name);
    let mut server = ControlServer::open(&name).unwrap();
    let (mut sender, mut receiver) = control_mailbox();
    let ctl = |cmd: &mut Command| {
        cmd.args(["ctl", "--cell"])
            .arg(&cell_path)
            .arg("stop")
            .current_dir(&scratch.0)
            .env_remove("RUST_BACKTRACE")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
    };

    // 1. pmc ctl as another user: refused with the reason (exit 2, it never connected);
    //    nothing reaches the server or the RT thread's mailbox.
    let mut cmd = as_intruder(PMC);
    ctl(&mut cmd);
    let mut child = cmd.spawn().unwrap();
    let start = Instant::now();
    let mut events = 0;
    while child.try_wait().unwrap().is_none() {
        server.serve(&mut sender, 0, true, None, |_| events += 1);
        assert_eq!(receiver.poll(), None, "a command reached the RT thread");
        assert!(start.elapsed() < SAFETY, "the child did not end");
        thread::sleep(Duration::from_millis(1));
    }
    server.serve(&mut sender, 0, true, None, |_| events += 1);
    assert_eq!(
        (events, server.pending()),
        (0, 0),
        "a request reached the executor"
    );
    assert_eq!(receiver.poll(), None, "a command reached the RT thread");
    let out = child.wait_with_output().unwrap();
    assert_refused_with_reason(&out, uid, "pmc ctl");
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));

    // 2. The cell's user: the same command is accepted.
    let mut cmd = Command::new(PMC);
    ctl(&mut cmd);
    let mut child = cmd.spawn().unwrap();
    let start = Instant::now();
    let mut taken = Vec::new();
    while child.try_wait().unwrap().is_none() {
        if let Some((seq, command)) = receiver.poll() {
            taken.push(command);
            receiver.report(seq, ControlOutcome::Accepted);
        }
        let now_ns = start.elapsed().as_nanos() as u64;
        server.serve(&mut sender, now_ns, true, None, |_| {});
        assert!(start.elapsed() < SAFETY, "the child did not end");
        thread::sleep(Duration::from_millis(1));
    }
    let out = child.wait_with_output().unwrap();
    let t = text(&out);
    assert!(out.status.success(), "{t}");
    assert_eq!(taken, [ControlCommand::Stop]);
    assert!(
        t.contains(&format!("pmc/{name}/control: stop: accepted")),
        "{t}"
    );
}

/// Child role, run as the intruder: a client that skips pmc's directory check and uses
/// iceoryx2 and the shared memory directly. Prints what each attempt got; fails if any
/// succeeds. A no-op when run as an ordinary test.
#[test]
fn child_bypasses_pmcs_check() {
    use iceoryx2::prelude::{NodeBuilder, ipc};
    let Ok(list) = std::env::var(CHILD_SHM) else {
        return;
    };
    // iceoryx2's own defaults, the directory of the cell's user.
    match NodeBuilder::new().create::<ipc::Service>() {
        Ok(_) => panic!("OPENED an iceoryx2 node in the cell's directory"),
        Err(e) => println!("node refused: {e:?}"),
    }
    let services = format!("{}services", ipc_root_dir());
    match std::fs::read_dir(&services) {
        Ok(_) => panic!("OPENED {services}"),
        Err(e) => println!("services directory refused: {:?}", e.kind()),
    }
    for path in list.split(':') {
        match std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
        {
            Ok(_) => panic!("OPENED {path} for writing"),
            Err(e) => println!("shm refused: {:?} ({path})", e.kind()),
        }
    }
}
