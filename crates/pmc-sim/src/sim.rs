//! The cell's four simulated drives on one bus: every frame goes to each drive, in motor order,
//! and their answers come back in that order.
//!
//! Pure code, like [`SimDrive`]: the bus loop (`bus.rs`) feeds it frames and the time.

#![forbid(unsafe_code)]

use core::time::Duration;

use super::drive::{
    DRIVE_FRAMES_MAX, DriveFrames, Shaft, SimDrive, SimDriveConfig, SimEvent, twin_skipped_syncs,
};
use super::fault::SimFaultSwitch;
use super::twin::{TwinConfig, TwinError, TwinPlant};
use pmc_config::{CELL_DRIVES, CellConfig};
use pmc_dynamics::ModelError;
use pmc_proto::can::{CanFrame, NodeId, decode_sync};

/// Most frames one call of [`DriveSim::on_frame`] or [`DriveSim::on_tick`] returns.
pub const SIM_FRAMES_MAX: usize = CELL_DRIVES * DRIVE_FRAMES_MAX;
/// The frames the four drives send in answer to one input.
pub type SimFrames = heapless::Vec<CanFrame, SIM_FRAMES_MAX>;

/// The four drives' configurations and when the simulation ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveSimConfig {
    /// The drives, in motor order (`psi_1L, psi_1R, psi_2L, psi_2R`).
    pub drives: [SimDriveConfig; CELL_DRIVES],
    /// End after answering this many SYNCs (`--exit-after-syncs`); `None` runs until stopped.
    pub exit_after_syncs: Option<u32>,
}

/// A fault switch addressed a node that is not a drive of the cell, or was given twice.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DriveSimConfigError {
    /// No drive has this node ID.
    #[error("{option} {node}: node {node} is not a drive of the cell (node-ids = {node_ids:?})")]
    NoSuchNode {
        /// The switch.
        option: &'static str,
        /// The node given.
        node: u8,
        /// The cell's node IDs.
        node_ids: [u8; CELL_DRIVES],
    },
    /// The same switch twice for one node.
    #[error("{option} is given twice for node {node}")]
    Duplicate {
        /// The switch.
        option: &'static str,
        /// The node.
        node: u8,
    },
}

impl DriveSimConfig {
    /// The cell's drives ([`SimDriveConfig::from_cell_drive`]: at rest at 0 counts, default
    /// servo model, no faults), running until stopped. Their SYNC timeout is the master's
    /// patience with them, `heartbeat-consumer-timeout-ms`, or 20 periods if that is longer:
    /// the drives wait as long for the master as it waits for them.
    pub fn from_cell(cell: &CellConfig) -> Self {
        let sync_timeout = Duration::from_millis(cell.heartbeat.consumer_timeout_ms.into())
            .max(Duration::from_micros(u64::from(cell.rt.period_us) * 20));
        Self {
            drives: cell.drives.map(|d| SimDriveConfig {
                sync_timeout: Some(sync_timeout),
                ..SimDriveConfig::from_cell_drive(&d, cell.heartbeat.producer_ms, cell.rt.period_us)
            }),
            exit_after_syncs: None,
        }
    }

    /// The cell's node IDs, in motor order.
    pub fn node_ids(&self) -> [u8; CELL_DRIVES] {
        self.drives.map(|d| d.node.get())
    }

    /// Adds a fault switch to the drive it addresses.
    pub fn add_fault(&mut self, switch: &SimFaultSwitch) -> Result<(), DriveSimConfigError> {
        let node_ids = self.node_ids();
        let node = switch.node();
        let drive = self
            .drives
            .iter_mut()
            .find(|d| d.node.get() == node)
            .ok_or(DriveSimConfigError::NoSuchNode {
                option: switch.option(),
                node,
                node_ids,
            })?;
        switch
            .apply(&mut drive.faults)
            .map_err(|option| DriveSimConfigError::Duplicate { option, node })
    }
}

/// The four simulated drives (see the module documentation).
#[derive(Debug, Clone)]
pub struct DriveSim {
    drives: [SimDrive; CELL_DRIVES],
    /// The physical twin the drives move; `None`: each drive moves its own ideal plant.
    twin: Option<TwinPlant>,
    /// When the last SYNC came (the twin's skipped-SYNC judgement).
    last_sync_at: Option<Duration>,
    exit_after_syncs: Option<u32>,
    syncs: u32,
}

impl DriveSim {
    /// The drives, powered off: they boot at the first [`on_tick`](Self::on_tick) or
    /// [`on_frame`](Self::on_frame).
    /// Each drive moves its own rigid inertia (`--plant ideal`).
    pub fn new(cfg: &DriveSimConfig) -> Self {
        Self {
            drives: cfg.drives.map(SimDrive::new),
            twin: None,
            last_sync_at: None,
            exit_after_syncs: cfg.exit_after_syncs,
            syncs: 0,
        }
    }

    /// The drives move one physical twin (`--plant twin`), at rest at the drives' power-on
    /// positions, brakes closed. Fails if the twin's friction is too stiff for its step at
    /// the cell's period or the power-on positions are no pose of its robot.
    pub fn with_twin(cfg: &DriveSimConfig, twin: TwinConfig) -> Result<Self, TwinError> {
        twin.validate(f64::from(cfg.drives[0].period_us) / 1e6)?;
        let psi = cfg.drives.map(|d| d.units.counts_to_rad(d.position_counts));
        Ok(Self {
            twin: Some(TwinPlant::new(twin, psi)?),
            ..Self::new(cfg)
        })
    }

    /// The model error that stopped the twin's robot (it left its workspace or reached a
    /// singular pose), once.
    pub fn take_twin_stop(&mut self) -> Option<ModelError> {
        self.twin.as_mut().and_then(TwinPlant::take_stop)
    }

    /// Hands one frame from the bus to every drive; returns their answers in motor order.
    /// Nothing is answered once [`finished`](Self::finished).
    pub fn on_frame(&mut self, frame: &CanFrame, now: Duration) -> SimFrames {
        let mut out = SimFrames::new();
        if self.finished() {
            return out;
        }
        if decode_sync(frame).is_ok() {
            self.syncs = self.syncs.saturating_add(1);
            if let Some(plant) = &mut self.twin {
                // One robot, one clock: the four drives bridge the same skipped periods, one
                // period all four at a time, so that each period's four torques move the
                // robot together (docs/drive-sim.md, "Skipped SYNCs on the twin").
                let interval = self
                    .last_sync_at
                    .map_or(Duration::ZERO, |t| now.saturating_sub(t));
                let missed = twin_skipped_syncs(&self.drives, interval);
                if missed > 0 {
                    for d in &mut self.drives {
                        d.note_missed_syncs(missed);
                    }
                }
                for _ in 0..missed {
                    for (motor, d) in self.drives.iter_mut().enumerate() {
                        let mut frames = DriveFrames::new();
                        let mut shaft = Shaft::Twin {
                            plant: &mut *plant,
                            motor,
                        };
                        d.bridge_one_period(now, &mut frames, &mut shaft);
                        for f in frames {
                            // Full only if every drive faulted at once; what is left is logged.
                            let _ = out.push(f);
                        }
                    }
                }
            }
            self.last_sync_at = Some(now);
        }
        for (motor, d) in self.drives.iter_mut().enumerate() {
            let mut shaft = match &mut self.twin {
                Some(plant) => Shaft::Twin { plant, motor },
                None => Shaft::Own,
            };
            out.extend(d.on_frame_in(frame, now, &mut shaft));
        }
        out
    }

    /// Lets time pass for every drive (boot-up, heartbeats, timed faults).
    pub fn on_tick(&mut self, now: Duration) -> SimFrames {
        let mut out = SimFrames::new();
        if self.finished() {
            return out;
        }
        for (motor, d) in self.drives.iter_mut().enumerate() {
            let mut shaft = match &mut self.twin {
                Some(plant) => Shaft::Twin { plant, motor },
                None => Shaft::Own,
            };
            out.extend(d.on_tick_in(now, &mut shaft));
        }
        out
    }

    /// Whether the SYNC count of `--exit-after-syncs` has been answered.
    pub fn finished(&self) -> bool {
        self.exit_after_syncs.is_some_and(|n| self.syncs >= n)
    }

    /// SYNCs seen on the bus.
    pub fn syncs_seen(&self) -> u32 {
        self.syncs
    }

    /// The drives, in motor order.
    pub fn drives(&self) -> &[SimDrive; CELL_DRIVES] {
        &self.drives
    }

    /// The drive with node ID `node`.
    pub fn drive(&self, node: NodeId) -> Option<&SimDrive> {
        self.drives.iter().find(|d| d.node() == node)
    }

    /// The oldest event of any drive not yet taken, with the drive's node ID (drives in
    /// motor order: all of the first drive's events, then the next drive's).
    pub fn pop_event(&mut self) -> Option<(NodeId, SimEvent)> {
        self.drives
            .iter_mut()
            .find_map(|d| d.pop_event().map(|e| (d.node(), e)))
    }

    /// Events dropped over all drives because nobody took them.
    pub fn events_dropped(&self) -> u32 {
        self.drives.iter().map(SimDrive::events_dropped).sum()
    }
}
