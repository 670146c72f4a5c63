//! The bus capture the hil-tests assert on: `candump -L` (can-utils) writing to a file, and that
//! file parsed here without the crate's decoder, so a bug in `peppermill::can` cannot hide in
//! both the executor and its check.

use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use super::{IFACE, can_receivers};

/// One classic frame of a `candump -L` log: (timestamp s, identifier, data bytes).
pub type Dumped = (f64, u16, Vec<u8>);

/// The classic frames of a `candump -L` log, in order. Lines that are not frames (none are
/// expected) are skipped; the ones that are must parse.
pub fn parse_candump(path: &Path) -> Vec<Dumped> {
    let file = std::fs::File::open(path).unwrap();
    std::io::BufReader::new(file)
        .lines()
        .map_while(Result::ok)
        .filter(|l| l.starts_with('(') && l.contains('#'))
        .map(|l| {
            // "(1700000000.123456) vcan0 201#0F00000001000F01"
            let mut it = l.split_whitespace();
            let ts = it
                .next()
                .and_then(|t| t.trim_matches(|c| c == '(' || c == ')').parse::<f64>().ok());
            let frame = it.nth(1).and_then(|f| f.split_once('#'));
            let (Some(ts), Some((id, data))) = (ts, frame) else {
                panic!("candump line {l:?}");
            };
            let bytes = (0..data.len() / 2)
                .map(|i| u8::from_str_radix(&data[2 * i..2 * i + 2], 16).unwrap())
                .collect();
            let id = u16::from_str_radix(id, 16).unwrap_or_else(|_| panic!("candump line {l:?}"));
            (ts, id, bytes)
        })
        .collect()
}

/// A running `candump -L` on [`IFACE`] writing to `dir/candump.log`; killed (our child) when
/// dropped.
pub struct Candump {
    child: Child,
    path: PathBuf,
}

impl Candump {
    /// Starts it and waits until its socket is bound, so it sees the first frame.
    pub fn start(dir: &Path) -> Self {
        let path = dir.join("candump.log");
        let before = can_receivers();
        // A 1 MiB receive buffer: a loaded guest must not drop frames before candump reads.
        let child = Command::new("candump")
            .args(["-L", "-r", "1048576", IFACE])
            .stdout(std::fs::File::create(&path).unwrap())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("candump (can-utils) is needed by this hil-test");
        let t0 = Instant::now();
        while can_receivers() <= before && t0.elapsed() < Duration::from_secs(3) {
            std::thread::sleep(Duration::from_millis(10));
        }
        Self { child, path }
    }

    /// The frames logged so far.
    pub fn frames(&self) -> Vec<Dumped> {
        parse_candump(&self.path)
    }

    /// SYNCs on the wire so far.
    pub fn syncs(&self) -> usize {
        self.frames().iter().filter(|f| f.1 == 0x080).count()
    }

    /// Waits until the wire shows `n` SYNCs (the executor streams); fails after 30 s.
    pub fn wait_syncs(&self, n: usize) {
        let t0 = Instant::now();
        while self.syncs() < n {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "the executor never sent {n} SYNCs"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Gives the last frames 100 ms to reach the log, stops candump and parses the log.
    pub fn finish(mut self) -> Vec<Dumped> {
        std::thread::sleep(Duration::from_millis(100));
        let _ = self.child.kill();
        let _ = self.child.wait();
        parse_candump(&self.path)
    }
}

impl Drop for Candump {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
