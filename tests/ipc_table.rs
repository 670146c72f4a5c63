//! The table hand-off between real processes: this test process plays the executor with a
//! `TableServer` and runs `pmc publish` as a child; a child re-exec of this binary plays an
//! executor that dies. Also `pmc table inspect` on real files.
//!
//! Each test uses its own cell name (pid and tag), so tests and concurrent runs never share a
//! service. Waits have generous safety limits only to turn a hang into a failure; nothing here
//! asserts a duration.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Output, Stdio};
use std::sync::OnceLock;
use std::thread;
use std::time::{Duration, Instant};

use peppermill::{
    CellConfig, LookupTable, Method, PlanRequest, PmcConfig, TableCellError, TableRejectCode,
    TableRejectReason, TableReply, TableReplyError, TableServer, encode, plan_adept,
    table_from_plan, validate_for_cell, write_file,
};

const PMC: &str = env!("CARGO_BIN_EXE_pmc");
/// Set in a child re-exec of this binary: the cell it serves.
const CHILD_CELL: &str = "PMC_IPC_TEST_CHILD_CELL";
const SAFETY: Duration = Duration::from_secs(60);

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A cell name of at most 15 bytes (it is the CAN interface of the cell file).
fn cell(tag: &str) -> String {
    format!("t{}{tag}", std::process::id())
}

fn pmc_config() -> &'static PmcConfig {
    static CFG: OnceLock<PmcConfig> = OnceLock::new();
    CFG.get_or_init(|| PmcConfig::load(&root().join("rt-config/pmc.toml")).unwrap())
}

/// The 1 Hz heuristic Adept cycle sampled at 2 ms: 500 samples, 52 068 bytes.
fn table() -> &'static LookupTable {
    static TABLE: OnceLock<LookupTable> = OnceLock::new();
    TABLE.get_or_init(|| {
        let cfg = pmc_config();
        let req = PlanRequest {
            freq_hz: 1.0,
            method: Method::Heuristic,
            samples: 600,
        };
        let plan = plan_adept(cfg, req).unwrap();
        table_from_plan(&plan, &cfg.robot, 0.002, 0x1234_5678_9abc_def0).unwrap()
    })
}

/// rt-config/cell.toml with `can.interface = cell` and, optionally, another peak torque.
fn cell_text(cell: &str, peak_torque_nm: Option<f64>) -> String {
    let text = std::fs::read_to_string(root().join("rt-config/cell.toml")).unwrap();
    let mut text = text.replace("interface = \"vcan0\"", &format!("interface = \"{cell}\""));
    if let Some(peak) = peak_torque_nm {
        // Peak >= rated is a rule of the file: smaller drives all round.
        text = text
            .replace("peak-torque-nm = 3.8", &format!("peak-torque-nm = {peak}"))
            .replace(
                "rated-torque-nm = 1.3",
                &format!("rated-torque-nm = {}", peak / 2.0),
            );
    }
    text
}

/// A scratch directory with the table and the cell file for `cell`.
struct Files {
    dir: PathBuf,
    table: PathBuf,
    cell_toml: PathBuf,
}

impl Files {
    fn new(cell: &str) -> Self {
        Self::with_table(cell, self::table())
    }

    fn with_table(cell: &str, table: &LookupTable) -> Self {
        let dir = std::env::temp_dir().join(format!("pmc-ipc-{cell}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("adept-1hz.pmct");
        write_file(&file, table).unwrap();
        let cell_toml = dir.join("cell.toml");
        std::fs::write(&cell_toml, cell_text(cell, None)).unwrap();
        Self {
            dir,
            table: file,
            cell_toml,
        }
    }
}

impl Drop for Files {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn publish_cmd(files: &Files, timeout_ms: u64) -> Command {
    publish_with_cell(files, &files.cell_toml, timeout_ms)
}

fn publish_with_cell(files: &Files, cell_toml: &Path, timeout_ms: u64) -> Command {
    let mut cmd = Command::new(PMC);
    cmd.arg("publish")
        .arg(&files.table)
        .arg("--cell")
        .arg(cell_toml)
        .arg("--robot")
        .arg(root().join("rt-config/pmc.toml"))
        .arg("--timeout-ms")
        .arg(timeout_ms.to_string())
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

/// Kills the child when dropped, so a failing test leaves no process behind.
struct Reaper(Option<Child>);

impl Reaper {
    fn child(&mut self) -> &mut Child {
        self.0.as_mut().unwrap()
    }

    fn wait_with_output(mut self) -> Output {
        self.0.take().unwrap().wait_with_output().unwrap()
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

/// Serves one request from the running `pmc publish` child like the executor: decode (done by
/// `poll`), validate against `cell` and `model_hash`, reply. Returns the child's output and the
/// reason given, if any.
fn serve_one(
    server: &mut TableServer,
    child: Reaper,
    cell: &CellConfig,
    model_hash: u64,
) -> (Output, Option<TableRejectReason>) {
    serve_one_expecting(server, child, table(), cell, model_hash)
}

fn serve_one_expecting(
    server: &mut TableServer,
    mut child: Reaper,
    expected: &LookupTable,
    cell: &CellConfig,
    model_hash: u64,
) -> (Output, Option<TableRejectReason>) {
    let start = Instant::now();
    let (id, decoded) = loop {
        if let Some(request) = server.poll() {
            break request;
        }
        if let Some(status) = child.child().try_wait().unwrap() {
            let (o, e) = text(&child.wait_with_output());
            panic!("pmc publish exited ({status}) before sending:\n{o}\n{e}");
        }
        assert!(start.elapsed() < SAFETY, "no request arrived");
        thread::sleep(Duration::from_millis(1));
    };
    let received = decoded.expect("the bytes decode");
    // The bytes crossed unchanged: the same table, the same encoding.
    assert_eq!(&received, expected);
    assert_eq!(encode(&received), encode(expected));
    assert_eq!(server.pending(), 1);
    let table_id = received.header().table_id;
    let verdict = validate_for_cell(&received, cell, model_hash)
        .err()
        .map(TableRejectReason::Cell);
    let reply = match &verdict {
        None => TableReply::accepted(id, table_id),
        Some(reason) => TableReply::rejected(id, table_id, reason),
    };
    server.reply(id, reply).unwrap();
    assert_eq!(server.pending(), 0);
    (child.wait_with_output(), verdict)
}

fn shipped_cell(cell: &str, peak_torque_nm: Option<f64>) -> CellConfig {
    CellConfig::parse(&cell_text(cell, peak_torque_nm), Path::new("cell.toml")).unwrap()
}

#[test]
fn an_accepted_table_exits_zero() {
    let name = cell("acc");
    let files = Files::new(&name);
    let mut server = TableServer::open(&name).unwrap();
    assert_eq!(server.service_name(), format!("pmc/{name}/table"));
    let child = Reaper(Some(publish_cmd(&files, 30_000).spawn().unwrap()));
    let hash = pmc_config().robot.model_hash();
    let (out, verdict) = serve_one(&mut server, child, &shipped_cell(&name, None), hash);
    let (stdout, stderr) = text(&out);
    assert_eq!(verdict, None);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert_eq!(
        stdout,
        format!(
            "pmc/{name}/table: table 0x123456789abcdef0 from {} accepted by the executor\n",
            files.table.display()
        )
    );
}

#[test]
fn a_one_megabyte_table_crosses_intact() {
    let name = cell("big");
    let cfg = pmc_config();
    let req = PlanRequest {
        freq_hz: 1.0,
        method: Method::Heuristic,
        samples: 600,
    };
    let plan = plan_adept(cfg, req).unwrap();
    // 4000 samples at 0.25 ms, format v2 (256-byte records): 1 024 068 bytes in one
    // shared-memory sample.
    let big = table_from_plan(&plan, &cfg.robot, 2.5e-4, 7).unwrap();
    assert_eq!(encode(&big).len(), 68 + 256 * 4000);
    let files = Files::with_table(&name, &big);
    let mut server = TableServer::open(&name).unwrap();
    let child = Reaper(Some(publish_cmd(&files, 30_000).spawn().unwrap()));
    let cell_cfg = shipped_cell(&name, None);
    let (out, verdict) =
        serve_one_expecting(&mut server, child, &big, &cell_cfg, cfg.robot.model_hash());
    assert_eq!(verdict, None);
    assert!(out.status.success(), "{:?}", text(&out));
}

#[test]
fn a_table_for_another_model_is_rejected_with_the_reason() {
    let name = cell("hash");
    let files = Files::new(&name);
    let mut server = TableServer::open(&name).unwrap();
    let child = Reaper(Some(publish_cmd(&files, 30_000).spawn().unwrap()));
    // This executor runs another robot model.
    let executor_hash = pmc_config().robot.model_hash() ^ 0xff;
    let (out, verdict) = serve_one(
        &mut server,
        child,
        &shipped_cell(&name, None),
        executor_hash,
    );
    let (stdout, stderr) = text(&out);
    assert_eq!(verdict.map(|r| r.code()), Some(TableRejectCode::ModelHash));
    assert!(!out.status.success());
    assert!(
        stdout.contains("rejected by the executor: model hash = 0x")
            && stdout.contains("planned for another robot model"),
        "{stdout}"
    );
    assert!(stderr.contains("reason code 3, ModelHash"), "{stderr}");
}

#[test]
fn a_table_over_the_executors_peak_torque_is_rejected_naming_sample_and_motor() {
    let name = cell("tq");
    let files = Files::new(&name);
    let mut server = TableServer::open(&name).unwrap();
    let child = Reaper(Some(publish_cmd(&files, 30_000).spawn().unwrap()));
    // The planner's cell file allows 3.8 N m; this executor's drives only 0.3 N m (the 1 Hz
    // heuristic cycle needs 0.47).
    let hash = pmc_config().robot.model_hash();
    let (out, verdict) = serve_one(&mut server, child, &shipped_cell(&name, Some(0.3)), hash);
    let (stdout, stderr) = text(&out);
    let Some(TableRejectReason::Cell(TableCellError::Torque {
        sample,
        motor,
        value_nm,
        limit_nm,
    })) = verdict
    else {
        panic!("{verdict:?}");
    };
    assert!(value_nm.abs() > 0.3 && limit_nm == 0.3);
    let expected = format!(
        "sample {sample}, motor {motor} ({}): tau_ff = {value_nm:.4} N m exceeds the peak \
         torque 0.3 N m",
        peppermill::MOTOR_NAMES[motor]
    );
    assert!(!out.status.success());
    assert!(stdout.contains(&expected), "{stdout}\nwanted: {expected}");
    assert!(stderr.contains("reason code 6, Torque"), "{stderr}");
}

#[test]
fn without_an_executor_publish_says_so() {
    let name = cell("none");
    let files = Files::new(&name);
    let out = publish_cmd(&files, 30_000).output().unwrap();
    let (stdout, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(stdout.is_empty(), "{stdout}");
    assert!(
        stderr.contains(&format!(
            "no executor is listening on service pmc/{name}/table"
        )),
        "{stderr}"
    );
}

#[test]
fn an_executor_that_does_not_answer_times_out() {
    let name = cell("mute");
    let files = Files::new(&name);
    // Takes the request and never answers.
    let mut server = TableServer::open(&name).unwrap();
    let mut child = Reaper(Some(publish_cmd(&files, 1000).spawn().unwrap()));
    let start = Instant::now();
    let id = loop {
        if let Some((id, _)) = server.poll() {
            break id;
        }
        assert!(start.elapsed() < SAFETY, "no request arrived");
        thread::sleep(Duration::from_millis(1));
    };
    // Checked well within the planner's second of patience.
    assert!(server.requester_waiting(id));
    let out = loop {
        if child.child().try_wait().unwrap().is_some() {
            break child.wait_with_output();
        }
        thread::sleep(Duration::from_millis(5));
    };
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(
        stderr.contains(&format!(
            "service pmc/{name}/table: the executor did not answer"
        )) && stderr.contains("within 1000 ms (it may still switch to the table"),
        "{stderr}"
    );
    // The planner has gone: the executor can tell, and a late reply reaches no one.
    assert!(!server.requester_waiting(id));
    assert_eq!(
        server.reply(id, TableReply::accepted(id, 0)),
        Err(TableReplyError::RequesterGone { request_id: id })
    );
    assert_eq!(server.pending(), 0);
}

#[test]
fn publish_checks_the_table_locally_before_sending() {
    let name = cell("loc");
    let files = Files::new(&name);
    let _server = TableServer::open(&name).unwrap();
    // Over the limits of the planner's own cell file: refused before any IPC.
    let tight = files.dir.join("tight.toml");
    std::fs::write(&tight, cell_text(&name, Some(0.3))).unwrap();
    let out = publish_with_cell(&files, &tight, 30_000).output().unwrap();
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(
        stderr.contains("not published, it fails the limits of")
            && stderr.contains("exceeds the peak torque 0.3 N m"),
        "{stderr}"
    );
    // A corrupt file: named, with the field and value.
    let mut bytes = std::fs::read(&files.table).unwrap();
    bytes[100] ^= 1;
    std::fs::write(&files.table, &bytes).unwrap();
    let out = publish_cmd(&files, 30_000).output().unwrap();
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(
        stderr.contains(&format!("{}: CRC-32 = 0x", files.table.display()))
            && stderr.contains("the table is corrupt"),
        "{stderr}"
    );
}

/// Reads the child's stdout until the line `ready`.
fn wait_ready(stdout: &mut BufReader<ChildStdout>) {
    let mut line = String::new();
    loop {
        line.clear();
        let n = stdout.read_line(&mut line).unwrap();
        assert!(n > 0, "the child ended before it was ready");
        // libtest prints `test NAME ... ` before the child's own output, on the same line.
        if line.trim_end().ends_with("ready") {
            return;
        }
    }
}

/// Child role: an executor that serves `$PMC_IPC_TEST_CHILD_CELL` and never answers, until it
/// is killed. A no-op when run as an ordinary test.
#[test]
fn child_executor_until_killed() {
    let Ok(name) = std::env::var(CHILD_CELL) else {
        return;
    };
    let _server = TableServer::open(&name).unwrap();
    println!("ready");
    // Killed by the parent; the limit only bounds an orphan's life.
    thread::sleep(SAFETY);
}

/// Child role: an executor that takes one request, says `received`, and never answers, until
/// it is killed. A no-op when run as an ordinary test.
#[test]
fn child_executor_that_takes_a_request() {
    let Ok(name) = std::env::var(CHILD_CELL) else {
        return;
    };
    let mut server = TableServer::open(&name).unwrap();
    println!("ready");
    let start = Instant::now();
    while server.poll().is_none() {
        assert!(start.elapsed() < SAFETY);
        thread::sleep(Duration::from_millis(1));
    }
    println!("received");
    thread::sleep(SAFETY);
}

fn spawn_child(test: &str, name: &str) -> (Reaper, BufReader<ChildStdout>) {
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([test, "--exact", "--nocapture", "--test-threads=1"])
        .env(CHILD_CELL, name)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let stdout = BufReader::new(child.stdout.take().unwrap());
    (Reaper(Some(child)), stdout)
}

#[test]
fn after_the_executor_is_killed_publish_reports_no_executor_and_a_new_one_can_start() {
    let name = cell("kill");
    let files = Files::new(&name);
    let (mut executor, mut stdout) = spawn_child("child_executor_until_killed", &name);
    wait_ready(&mut stdout);
    // SIGKILL: no destructor runs, the executor's node, service entry and server stay behind.
    executor.child().kill().unwrap();
    executor.child().wait().unwrap();
    drop(executor);
    // The planner removes the dead node's resources and finds no server, instead of sending
    // into a dead one and timing out.
    let out = publish_cmd(&files, 30_000).output().unwrap();
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(
        stderr.contains(&format!(
            "no executor is listening on service pmc/{name}/table"
        )),
        "{stderr}"
    );
    // A new executor starts (the service admits one server: the dead one is gone) and serves.
    let mut server = TableServer::open(&name).unwrap();
    let child = Reaper(Some(publish_cmd(&files, 30_000).spawn().unwrap()));
    let hash = pmc_config().robot.model_hash();
    let (out, verdict) = serve_one(&mut server, child, &shipped_cell(&name, None), hash);
    assert_eq!(verdict, None);
    assert!(out.status.success(), "{:?}", text(&out));
}

#[test]
fn an_executor_killed_while_holding_the_request_is_reported_as_gone() {
    let name = cell("gone");
    let files = Files::new(&name);
    let (mut executor, mut stdout) = spawn_child("child_executor_that_takes_a_request", &name);
    wait_ready(&mut stdout);
    let mut publish = Reaper(Some(publish_cmd(&files, 30_000).spawn().unwrap()));
    let mut line = String::new();
    while !line.contains("received") {
        line.clear();
        assert!(
            stdout.read_line(&mut line).unwrap() > 0,
            "the executor ended"
        );
    }
    executor.child().kill().unwrap();
    executor.child().wait().unwrap();
    let start = Instant::now();
    while publish.child().try_wait().unwrap().is_none() {
        assert!(start.elapsed() < SAFETY);
        thread::sleep(Duration::from_millis(5));
    }
    let out = publish.wait_with_output();
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(
        stderr.contains(&format!(
            "service pmc/{name}/table: the executor went away before answering request"
        )),
        "{stderr}"
    );
}

#[test]
fn a_second_executor_for_the_same_cell_is_refused() {
    let name = cell("two");
    let _first = TableServer::open(&name).unwrap();
    let e = TableServer::open(&name).unwrap_err();
    assert!(
        e.to_string()
            .contains("another executor already serves this cell"),
        "{e}"
    );
}

#[test]
fn table_inspect_summarises_a_valid_table_and_names_what_is_wrong_with_a_bad_one() {
    let name = cell("insp");
    let files = Files::new(&name);
    let inspect = |path: &Path| {
        Command::new(PMC)
            .args(["table", "inspect"])
            .arg(path)
            .env_remove("RUST_BACKTRACE")
            .output()
            .unwrap()
    };
    let out = inspect(&files.table);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    let expected_head = format!(
        "{}: valid .pmct v2 cycle table, 128068 bytes\nmethod         heuristic\nfrequency      1 Hz\n",
        files.table.display()
    );
    assert!(stdout.starts_with(&expected_head), "{stdout}");
    assert!(
        stdout.contains("sample period  2.000000 ms, 500 samples\n"),
        "{stdout}"
    );
    assert!(
        stdout.contains("table id       0x123456789abcdef0\n"),
        "{stdout}"
    );
    assert!(stdout.contains(&format!(
        "model hash     {:#018x}\n",
        pmc_config().robot.model_hash()
    )));
    assert_eq!(stdout.lines().count(), 13, "{stdout}");

    let bytes = std::fs::read(&files.table).unwrap();
    let bad = files.dir.join("bad.pmct");
    let mut flipped = bytes.clone();
    flipped[4] = 3; // format version (the planner writes 2)
    std::fs::write(&bad, &flipped).unwrap();
    let out = inspect(&bad);
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(
        stderr.contains(&format!(
            "{}: format version = 3 is not supported",
            bad.display()
        )),
        "{stderr}"
    );
    std::fs::write(&bad, &bytes[..bytes.len() - 1]).unwrap();
    let out = inspect(&bad);
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(
        stderr.contains("128067 bytes, but the header's sample count = 500 makes 128068 bytes"),
        "{stderr}"
    );
}
