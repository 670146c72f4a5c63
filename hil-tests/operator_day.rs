//! A cell operator's day on a real kernel CAN bus: drive-sim powers on away from the cycle,
//! `pmc move-to-start` brings the robot to the table's start, five cycles run, `pmc ctl stop`
//! stops on the path mid-cycle, `resume`, `override 0.5` for a cycle, `stop-at-cycle-end`,
//! `pmc park`. Judged on the wire (`candump` of the executor's RPDO1s): every setpoint is
//! continuous (no step above the speed limit times the period), every feed-forward within the
//! peak, and every setpoint from the transfer's end to the park's start, the stop included, is
//! a pose of the planned path (forward kinematics of the streamed counts against pmc-model's
//! Adept path, not the table) within 1e-4 m and rad. Telemetry only says when to send the next
//! command and which phases were passed; its timing is never judged.

mod common;

use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread;
use std::time::{Duration, Instant};

use common::*;
use peppermill::{
    CellConfig, ForwardKinematicsOptions, Kinematics, Method, PlanRequest, PmcConfig, Pose,
    TelemetrySample, TelemetrySubscriber, plan_adept, table_from_plan, write_file,
};
use pmc_proto::telemetry::{
    PATH_MOTION_DONE, PATH_ON_SCHEDULE, PATH_STOP_AT_CYCLE_END, PATH_STOPPED, PATH_STOPPING,
};

const TABLE_ID: u64 = 0x1A;
/// How far from the table's start drive-sim powers on (rad, each motor).
const AWAY_RAD: f64 = 0.8;
/// A generous bound on any one wait (the guest may stall; no timing is judged).
const WAIT: Duration = Duration::from_secs(90);

/// Every telemetry sample, read on its own thread.
struct Watch {
    stop: Arc<AtomicBool>,
    seen: Arc<std::sync::Mutex<Vec<TelemetrySample>>>,
    thread: Option<thread::JoinHandle<()>>,
}

impl Watch {
    fn start() -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let seen = Arc::new(std::sync::Mutex::new(Vec::new()));
        let (flag, store) = (Arc::clone(&stop), Arc::clone(&seen));
        let thread = thread::spawn(move || {
            let mut sub = loop {
                match TelemetrySubscriber::open(IFACE) {
                    Ok(s) => break s,
                    Err(_) if !flag.load(Ordering::Relaxed) => {
                        thread::sleep(Duration::from_millis(50))
                    }
                    Err(_) => return,
                }
            };
            while !flag.load(Ordering::Relaxed) {
                while let Some(s) = sub.try_recv() {
                    store.lock().unwrap().push(s);
                }
                thread::sleep(Duration::from_millis(2));
            }
        });
        Self {
            stop,
            seen,
            thread: Some(thread),
        }
    }

    fn last(&self) -> Option<TelemetrySample> {
        self.seen.lock().unwrap().last().copied()
    }

    /// Waits until the newest sample satisfies `cond`; fails naming `what` after [`WAIT`].
    fn until(&self, what: &str, cond: impl Fn(&TelemetrySample) -> bool) -> TelemetrySample {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.last().filter(|s| cond(s)) {
                return s;
            }
            assert!(t0.elapsed() < WAIT, "never {what}: last {:?}", self.last());
            thread::sleep(Duration::from_millis(5));
        }
    }

    fn finish(mut self) -> Vec<TelemetrySample> {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        std::mem::take(&mut *self.seen.lock().unwrap())
    }
}

fn pmc(args: &[&str]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_pmc"))
        .args(args)
        .current_dir(manifest())
        .output()
        .expect("pmc runs");
    eprintln!(
        "--- pmc {}: {}\n{}{}",
        args.join(" "),
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn ctl(cell: &str, cmd: &[&str]) {
    let mut args = vec!["ctl", "--cell", cell];
    args.extend_from_slice(cmd);
    let out = pmc(&args);
    assert!(out.status.success(), "pmc ctl {cmd:?} refused");
}

/// The closest pose of the planned path to `x`: the largest of |dx|, |dy|, |dz| (m) and
/// |dphi| (rad) to the nearest of `dense` (the path sampled finely), refined by a golden
/// section search in `s` around it.
fn path_distance(x: &Pose, dense: &[(usize, f64, Pose)], legs: &peppermill::Cycle) -> f64 {
    let dist = |p: &Pose| (0..4).map(|i| (p[i] - x[i]).abs()).fold(0.0, f64::max);
    let (k, _) = dense
        .iter()
        .enumerate()
        .map(|(k, (_, _, p))| (k, dist(p)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap();
    let (leg, s0, _) = dense[k];
    let step = 1.0 / DENSE as f64;
    let path = &legs.legs[leg].path;
    let f = |s: f64| dist(&path.point(s.clamp(0.0, 1.0)).x);
    let (mut lo, mut hi) = (s0 - step, s0 + step);
    let g = 0.5 * (5f64.sqrt() - 1.0);
    for _ in 0..60 {
        let (a, b) = (hi - g * (hi - lo), lo + g * (hi - lo));
        if f(a) < f(b) {
            hi = b;
        } else {
            lo = a;
        }
    }
    f(0.5 * (lo + hi)).min(dist(&dense[k].2))
}

/// Points per leg of the dense path.
const DENSE: usize = 4000;

#[test]
#[ignore = "needs vcan0: run through hil-tests/run-hil.sh (docs/hil.md)"]
fn power_on_away_move_to_start_cycles_stop_on_path_resume_override_stop_at_end_park() {
    require_bus();
    let dir = TempDir::new("day");
    let cell_path = cell_toml(&dir.0, &[]);
    let cell_arg = cell_path.to_str().unwrap().to_string();
    let cell = CellConfig::load(&cell_path).unwrap();
    let pmc_cfg = PmcConfig::load(&manifest().join("rt-config/pmc.toml")).unwrap();
    let robot = &pmc_cfg.robot;
    // The table: the 1 Hz heuristic Adept cycle, sampled at 0.5 ms (the loop reads it at 10 ms;
    // at an override between samples). The largest distance seen is then 4.49e-5 in every run,
    // at the end of a leg: the wire's position resolution (one count is 4.8e-5 rad of a motor).
    // One run with 2 ms samples saw 9.0e-5.
    let req = PlanRequest {
        freq_hz: 1.0,
        method: Method::Heuristic,
        samples: 600,
    };
    let plan = plan_adept(&pmc_cfg, req).expect("the Adept cycle plans");
    let table = table_from_plan(&plan, robot, 0.0005, TABLE_ID).unwrap();
    let table_path = dir.0.join("adept.pmct");
    write_file(&table_path, &table).unwrap();
    let start = table.records()[0].psi;
    let power_on: Vec<String> = start.iter().map(|p| format!("{}", p + AWAY_RAD)).collect();
    let cycle_s = table.header().cycle_time_s;

    let dump = Candump::start(&dir.0);
    let before = can_receivers();
    let _sim = {
        let child = Command::new(env!("CARGO_BIN_EXE_pmc"))
            .args(["drive-sim", "--cell", &cell_arg, "--iface", IFACE])
            .args(["--plant", "ideal", "--position-rad", &power_on.join(",")])
            .current_dir(manifest())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("pmc drive-sim runs");
        DriveSim(child)
    };
    wait_receivers(before, 1, "drive-sim");
    let watch = Watch::start();
    let mut exec = Command::new(env!("CARGO_BIN_EXE_pmc"))
        .args([
            "executor",
            "--cell",
            &cell_arg,
            "--robot",
            "rt-config/pmc.toml",
        ])
        .args(["--iface", IFACE])
        .current_dir(manifest())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("pmc executor runs");
    watch.until("holding in Operation Enabled", |s| {
        s.flags & peppermill::FLAG_OPERATION_ENABLED != 0 && s.table_id == 0
    });

    // Move to start: the transfer, then the table (accepted once the motion ended there).
    let out = pmc(&[
        "move-to-start",
        table_path.to_str().unwrap(),
        "--cell",
        &cell_arg,
        "--iface",
        IFACE,
    ]);
    assert!(out.status.success(), "pmc move-to-start failed");
    watch.until("five cycles of the table", |s| {
        s.table_id == TABLE_ID && s.table_cycle >= 5
    });
    // Stop on the path mid-cycle, hold, resume. `pmc ctl stop` is sent once telemetry says
    // mid-cycle; a loaded guest can start the ctl process so late that the stop lands in the
    // next cycle (seen: at rest again 0.21 T into it). Such a stop is still a stop on the path
    // (the wire checks below judge every one), but not the one asked for: resume and stop at
    // the next mid-cycle, at most five tries (a starved guest, this machine: none of three
    // mid-cycle).
    const STOP_TRIES: u32 = 5;
    let mut tries = 0;
    let (stopped, resumed) = loop {
        tries += 1;
        watch.until("mid-cycle", |s| {
            s.table_id == TABLE_ID
                && s.path_state == PATH_ON_SCHEDULE
                && s.t_cycle_s > 0.35 * cycle_s
                && s.t_cycle_s < 0.45 * cycle_s
        });
        ctl(&cell_arg, &["stop"]);
        let stopped = watch.until("stopped on the path", |s| s.path_state == PATH_STOPPED);
        let mid = stopped.t_cycle_s > 0.3 * cycle_s && stopped.t_cycle_s < 0.9 * cycle_s;
        assert!(
            mid || tries < STOP_TRIES,
            "the stop was mid-cycle in none of {STOP_TRIES} tries: the last at {} s of {cycle_s} s",
            stopped.t_cycle_s
        );
        if !mid {
            eprintln!(
                "the stop came to rest at {} s of the {cycle_s} s cycle, not mid-cycle (the \
                 command came late): resume and stop again ({} of {STOP_TRIES})",
                stopped.t_cycle_s,
                tries + 1
            );
        }
        thread::sleep(Duration::from_millis(300));
        ctl(&cell_arg, &["resume"]);
        let resumed = watch.until("back on the schedule", |s| {
            s.path_state == PATH_ON_SCHEDULE && s.speed_rate == 1.0 && s.tick > stopped.tick
        });
        if mid {
            break (stopped, resumed);
        }
    };
    // Override 0.5 for one whole cycle.
    ctl(&cell_arg, &["override", "0.5"]);
    let slow = watch.until("at half speed", |s| s.speed_rate == 0.5);
    watch.until("a whole cycle at half speed", |s| {
        s.table_cycle >= slow.table_cycle + 2 && s.speed_rate == 0.5
    });
    ctl(&cell_arg, &["override", "1"]);
    watch.until("full speed again", |s| s.speed_rate == 1.0);
    // Stop at the cycle's end, then park.
    ctl(&cell_arg, &["stop-at-cycle-end"]);
    watch.until("running to the cycle's end", |s| {
        s.path_state == PATH_STOP_AT_CYCLE_END || s.path_state == PATH_STOPPED
    });
    let held = watch.until("held at the cycle's end", |s| s.path_state == PATH_STOPPED);
    assert_eq!(held.t_cycle_s, 0.0, "held at the table's start");
    let out = pmc(&["park", "--cell", &cell_arg, "--iface", IFACE]);
    assert!(out.status.success(), "pmc park failed");
    let parked = watch.until("parked", |s| {
        s.path_state == PATH_MOTION_DONE && s.table_id != TABLE_ID
    });
    let park = cell
        .park_position_rad
        .expect("the shipped cell has a park pose");
    thread::sleep(Duration::from_millis(200));
    let _ = Command::new("kill")
        .args(["-INT", &exec.id().to_string()])
        .status();
    let status = exec.wait().unwrap();
    let mut exec_out = String::new();
    if let Some(mut o) = exec.stdout.take() {
        use std::io::Read;
        let _ = o.read_to_string(&mut exec_out);
    }
    eprintln!("--- executor ({status})\n{exec_out}");
    let seen = watch.finish();
    let frames = dump.finish();

    // What telemetry says happened, in order.
    let states: Vec<u8> = seen.iter().map(|s| s.path_state).collect();
    for state in [
        PATH_STOPPING,
        PATH_STOPPED,
        PATH_STOP_AT_CYCLE_END,
        PATH_MOTION_DONE,
    ] {
        assert!(states.contains(&state), "path state {state} never seen");
    }
    assert!(resumed.tick > stopped.tick && parked.tick > held.tick);
    for j in 0..4 {
        assert!(
            (parked.psi_set_rad[j] - park[j]).abs() < 1e-6,
            "parked at the cell's pose: {:?} vs {park:?}",
            parked.psi_set_rad
        );
    }

    // The wire: per SYNC, the four RPDO1s before it.
    let nodes = cell.drives.map(|d| d.node_id.get());
    let units = cell.drives.map(|d| d.units);
    let mut ticks: Vec<[(i32, i16); 4]> = Vec::new();
    let mut cur: [Option<(i32, i16)>; 4] = [None; 4];
    for (_, id, data) in &frames {
        if *id == 0x080 {
            if let [Some(a), Some(b), Some(c), Some(d)] = cur {
                ticks.push([a, b, c, d]);
            }
            cur = [None; 4];
            continue;
        }
        if let Some(j) = nodes.iter().position(|n| u16::from(*n) + 0x200 == *id) {
            assert_eq!(data.len(), 8, "RPDO1 of node {}: {data:?}", nodes[j]);
            let counts = i32::from_le_bytes([data[2], data[3], data[4], data[5]]);
            let tau = i16::from_le_bytes([data[6], data[7]]);
            cur[j] = Some((counts, tau));
        }
    }
    assert!(ticks.len() > 1000, "{} ticks on the wire", ticks.len());
    let period_s = f64::from(cell.rt.period_us) / 1e6;
    let mut max_step = [0.0f64; 4];
    // A deadline the executor missed sends no frames: the setpoint of the next SYNC is periods
    // later. Which tick a wire setpoint belongs to is read from the telemetry: walking the wire
    // in order, the first tick after the previous one whose sample reports the same four counts
    // (without one, one period).
    let mut ticks_by: std::collections::HashMap<[i32; 4], Vec<u64>> = Default::default();
    for s in &seen {
        let c: Option<Vec<i32>> = (0..4)
            .map(|j| units[j].rad_to_counts(s.psi_set_rad[j]).ok())
            .collect();
        if let Some(Ok(c)) = c.map(<[i32; 4]>::try_from) {
            ticks_by.entry(c).or_default().push(s.tick);
        }
    }
    let counts_of = |t: &[(i32, i16); 4]| [t[0].0, t[1].0, t[2].0, t[3].0];
    let mut at: Option<u64> = None;
    let mut skipped = 0u64;
    let mut gaps = Vec::with_capacity(ticks.len());
    let mut aligned = Vec::with_capacity(ticks.len());
    for t in &ticks {
        let next = ticks_by
            .get(&counts_of(t))
            .and_then(|l| l.iter().copied().find(|&k| at.is_none_or(|a| k > a)));
        gaps.push(match (at, next) {
            (Some(a), Some(k)) => k - a,
            _ => 1,
        });
        if next.is_some() {
            at = next;
        }
        aligned.push(next);
    }
    for (i, w) in ticks.windows(2).enumerate() {
        let periods = gaps[i + 1];
        skipped += periods - 1;
        let periods = periods as f64;
        for j in 0..4 {
            let step = units[j].counts_to_rad(w[1][j].0) - units[j].counts_to_rad(w[0][j].0);
            max_step[j] = max_step[j].max(step.abs() / periods);
            let limit = cell.drives[j].speed_limit_rad_s * period_s * periods;
            assert!(
                step.abs() <= limit,
                "wire tick {}: motor {j} stepped {step} rad over {periods} periods, more than \
                 {limit} rad",
                i + 1
            );
            let tau = units[j].permille_to_nm(w[1][j].1);
            assert!(
                tau.abs() <= cell.drives[j].peak_torque_nm + 1e-9,
                "motor {j}: feed-forward {tau} N m beyond the peak"
            );
        }
    }
    // From the transfer's end (the first tick at the table's start) to the park's start (the
    // last there): every setpoint is a pose of the planned path.
    let start_counts: [i32; 4] = std::array::from_fn(|j| units[j].rad_to_counts(start[j]).unwrap());
    let at_start = |t: &[(i32, i16); 4]| (0..4).all(|j| (t[j].0 - start_counts[j]).abs() <= 1);
    let first = ticks
        .iter()
        .position(at_start)
        .expect("the transfer reached the start");
    let last = ticks.iter().rposition(at_start).unwrap();
    assert!(
        last > first + 500,
        "the table ran on the wire ({first}..{last})"
    );
    let mut dense = Vec::new();
    for (leg, l) in plan.cycle.legs.iter().enumerate() {
        for k in 0..=DENSE {
            let s = k as f64 / DENSE as f64;
            dense.push((leg, s, l.path.point(s).x));
        }
    }
    let mut guess = ForwardKinematicsOptions::default();
    let mut worst = 0.0f64;
    let mut worst_at = first;
    for (i, t) in ticks.iter().enumerate().take(last + 1).skip(first) {
        let psi: [f64; 4] = std::array::from_fn(|j| units[j].counts_to_rad(t[j].0));
        let x = robot
            .forward_kinematics(&psi, &guess)
            .expect("FK of a streamed setpoint");
        guess.guess = x;
        let d = path_distance(&x, &dense, &plan.cycle);
        if d > worst {
            (worst, worst_at) = (d, i);
        }
    }
    let state_at = |i: usize| {
        aligned[i]
            .and_then(|k| seen.iter().find(|s| s.tick == k))
            .map(|s| {
                format!(
                    "tick {}: state {}, rate {}, table time {:.4} s, path s {:.4}",
                    s.tick, s.path_state, s.speed_rate, s.t_cycle_s, s.path_s
                )
            })
            .unwrap_or_default()
    };
    eprintln!(
        "the pose farthest from the path: wire tick {worst_at}, {}",
        state_at(worst_at)
    );
    let stop_ticks = seen
        .iter()
        .filter(|s| s.path_state == PATH_STOPPING)
        .count();
    eprintln!(
        "wire: {} ticks, the table's {first}..={last}; largest step per motor and period {max_step:.4?} rad ({skipped} periods skipped by late ticks); \
         largest distance of a streamed pose to the planned path {worst:.2e} (m, rad); \
         telemetry: {stop_ticks} ticks stopping",
        ticks.len()
    );
    assert!(stop_ticks > 5, "the stop took {stop_ticks} ticks");
    assert!(
        worst <= 1e-4,
        "a streamed pose {worst:e} off the planned path"
    );
}
