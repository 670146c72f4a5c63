//! Names and nodes: the one place that decides what the services of a cell are called, which
//! iceoryx2 configuration every pmc process uses, and how stale resources of dead processes are
//! removed. docs/ipc.md describes the result.

use iceoryx2::node::NodeCreationFailure;
use iceoryx2::prelude::{Config, Node, NodeBuilder, NodeName, ServiceName, ipc_threadsafe};

use super::reap::{reap_abandoned_nodes, remove_unfinished_tags};
use crate::config::CellConfig;

/// The iceoryx2 service variant of every pmc port: inter-process, and `Send` so that a port
/// opened at start-up can move to the thread that uses it (its ports take an internal mutex,
/// which is why none of them is used on the real-time thread).
pub(crate) type PmcService = ipc_threadsafe::Service;

/// Prefix of every pmc service name: `pmc/<cell>/<service>`.
pub const IPC_SERVICE_PREFIX: &str = "pmc/";

/// Longest cell name, in bytes.
pub const CELL_NAME_MAX_LEN: usize = 32;

/// Why a cell name cannot name iceoryx2 services.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CellNameError {
    /// Empty, too long, or a character outside `A-Z a-z 0-9 . _ -` (or a leading `.`).
    #[error(
        "cell name {name:?} is not valid: it must be 1 to {CELL_NAME_MAX_LEN} characters of \
         A-Z a-z 0-9 . _ - and not start with '.'"
    )]
    Invalid {
        /// The name given.
        name: String,
    },
}

/// The cell name the services of `cell` are registered under: its CAN interface
/// (`can.interface` of rt-config/cell.toml, e.g. `vcan0`).
///
/// A cell is one CAN bus, and two executors on one host drive two buses, so the interface names
/// a cell uniquely on its host without another configuration key. The executor and `pmc publish`
/// both derive the name from the same file this way.
pub fn cell_name(cell: &CellConfig) -> &str {
    cell.can.interface.as_str()
}

/// Checks that `cell` can be used in service names (see [`CellNameError`]).
pub fn check_cell_name(cell: &str) -> Result<(), CellNameError> {
    let ok_char = |c: char| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-');
    let ok = !cell.is_empty()
        && cell.len() <= CELL_NAME_MAX_LEN
        && !cell.starts_with('.')
        && cell.chars().all(ok_char);
    if ok {
        Ok(())
    } else {
        Err(CellNameError::Invalid {
            name: cell.to_string(),
        })
    }
}

/// `pmc/<cell>/table`: the request-response service that hands tables to the executor.
pub fn table_service_name(cell: &str) -> Result<String, CellNameError> {
    check_cell_name(cell)?;
    Ok(format!("{IPC_SERVICE_PREFIX}{cell}/table"))
}

/// `pmc/<cell>/telemetry`: the publish-subscribe service of the executor's per-cycle samples.
pub fn telemetry_service_name(cell: &str) -> Result<String, CellNameError> {
    check_cell_name(cell)?;
    Ok(format!("{IPC_SERVICE_PREFIX}{cell}/telemetry"))
}

/// `pmc/<cell>/control`: the request-response service of the operator's commands (`pmc ctl`).
pub fn control_service_name(cell: &str) -> Result<String, CellNameError> {
    check_cell_name(cell)?;
    Ok(format!("{IPC_SERVICE_PREFIX}{cell}/control"))
}

/// What the removal of dead nodes' stale resources at start-up found
/// (`Node::try_cleanup_dead_nodes`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct IpcCleanup {
    /// Dead nodes whose resources were removed.
    pub removed: u64,
    /// Dead nodes that could not be removed (owned by another user, or being removed by another
    /// process at the same moment).
    pub failed: u64,
    /// Folders of nodes whose process died inside iceoryx2's node creation, which iceoryx2 0.10
    /// never removes; pmc removes them after iceoryx2's clean-up (docs/ipc.md, "Abandoned node
    /// folders").
    pub abandoned: u64,
    /// Service and port tags dead nodes were still creating, which iceoryx2 0.10's clean-up
    /// never sees and which kept it from removing those nodes; pmc removes them before
    /// iceoryx2's clean-up (docs/ipc.md, "Unfinished tags").
    pub unfinished_tags: u64,
}

/// A user, as messages name it: `user pmc (uid 1000)`, or `uid 1000` without a name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UserId {
    /// The numeric user id.
    pub uid: u32,
    /// The name from the user database, if it has one.
    pub name: Option<String>,
}

impl UserId {
    fn of(uid: u32) -> Self {
        Self {
            uid,
            name: user_name(uid),
        }
    }
}

impl std::fmt::Display for UserId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.name {
            Some(name) => write!(f, "user {name} (uid {})", self.uid),
            None => write!(f, "uid {}", self.uid),
        }
    }
}

/// Why this process may not use the iceoryx2 services of the host's cells (docs/ipc.md,
/// "Permissions"): the cell's user is the owner of the iceoryx2 root directory.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IpcAccessError {
    /// The directory belongs to another user: this process is not the cell's user.
    #[error(
        "permission denied: the iceoryx2 directory {dir} belongs to {owner}, the cell's user, \
         and this process runs as {me}; only the cell's user may publish tables or connect to \
         the executor (docs/ipc.md, Permissions)"
    )]
    NotCellUser {
        /// The iceoryx2 root directory.
        dir: String,
        /// Its owner.
        owner: UserId,
        /// This process's effective user.
        me: UserId,
    },
    /// Group or others may write the directory, so another user could replace the services'
    /// files: nothing in it can be trusted.
    #[error(
        "refused: the iceoryx2 directory {dir} (owner {owner}, mode {mode:04o}) is writable by \
         users other than its owner, who could replace the cell's services; remove it with no \
         pmc process running and start the executor again (docs/ipc.md, Permissions)"
    )]
    WritableByOthers {
        /// The iceoryx2 root directory.
        dir: String,
        /// Its owner.
        owner: UserId,
        /// Its permission bits.
        mode: u32,
    },
    /// The directory exists but is no directory, or cannot be inspected.
    #[error("cannot use the iceoryx2 directory {dir}: {reason}")]
    Inspect {
        /// The iceoryx2 root directory.
        dir: String,
        /// What went wrong.
        reason: String,
    },
}

/// What [`ipc_dir_verdict`] decides about the iceoryx2 root directory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum DirVerdict {
    /// Owned by this process's user and writable by nobody else.
    Ours,
    /// Owned by another user.
    OtherOwner,
    /// Owned by us, but group or others may write it.
    WritableByOthers,
}

/// The rule, pure: the directory must belong to this process's effective user (root included:
/// root is no exception, a directory another user made is not the cell's) and must not be
/// writable by group or others.
fn ipc_dir_verdict(owner_uid: u32, mode: u32, euid: u32) -> DirVerdict {
    if owner_uid != euid {
        DirVerdict::OtherOwner
    } else if mode & 0o022 != 0 {
        DirVerdict::WritableByOthers
    } else {
        DirVerdict::Ours
    }
}

/// This process's effective user id.
fn effective_uid() -> u32 {
    // SAFETY: geteuid takes no arguments, cannot fail and touches no memory of ours.
    unsafe { libc::geteuid() }
}

/// The user database's name for `uid` (`getpwuid_r`), if any.
fn user_name(uid: u32) -> Option<String> {
    let mut buf = vec![0 as libc::c_char; 4096];
    // SAFETY: all-zero is a valid `passwd` (null pointers, zero ids); getpwuid_r fills it.
    let mut pwd: libc::passwd = unsafe { std::mem::zeroed() };
    let mut result: *mut libc::passwd = std::ptr::null_mut();
    // SAFETY: every pointer is to a live local of the stated size; the strings getpwuid_r
    // writes live in `buf`, which outlives the reads below.
    let rc = unsafe { libc::getpwuid_r(uid, &mut pwd, buf.as_mut_ptr(), buf.len(), &mut result) };
    if rc != 0 || result.is_null() || pwd.pw_name.is_null() {
        return None;
    }
    // SAFETY: on success pw_name points to a NUL-terminated string inside `buf`.
    let name = unsafe { std::ffi::CStr::from_ptr(pwd.pw_name) };
    Some(name.to_string_lossy().into_owned())
}

/// Checks the iceoryx2 root directory `dir` against [`ipc_dir_verdict`]; a missing directory
/// passes (iceoryx2 creates it, `0750`, for this user; [`open_node`] checks again after).
fn check_ipc_dir(dir: &str) -> Result<(), IpcAccessError> {
    use std::os::unix::fs::MetadataExt;
    let meta = match std::fs::symlink_metadata(dir) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => {
            return Err(IpcAccessError::Inspect {
                dir: dir.to_string(),
                reason: e.to_string(),
            });
        }
    };
    if !meta.file_type().is_dir() {
        return Err(IpcAccessError::Inspect {
            dir: dir.to_string(),
            reason: "it is not a directory (a symbolic link or a file)".to_string(),
        });
    }
    let euid = effective_uid();
    let mode = meta.mode() & 0o7777;
    match ipc_dir_verdict(meta.uid(), mode, euid) {
        DirVerdict::Ours => Ok(()),
        DirVerdict::OtherOwner => Err(IpcAccessError::NotCellUser {
            dir: dir.to_string(),
            owner: UserId::of(meta.uid()),
            me: UserId::of(euid),
        }),
        DirVerdict::WritableByOthers => Err(IpcAccessError::WritableByOthers {
            dir: dir.to_string(),
            owner: UserId::of(meta.uid()),
            mode,
        }),
    }
}

/// Failure to create the iceoryx2 node of a pmc process.
#[derive(Debug, Clone, thiserror::Error)]
pub enum NodeOpenError {
    /// This process may not use the cell's services (docs/ipc.md, "Permissions").
    #[error("cannot create the iceoryx2 node {name:?}: {reason}")]
    Access {
        /// The node's name.
        name: &'static str,
        /// Why not.
        reason: IpcAccessError,
    },
    /// iceoryx2 could not create the node.
    #[error("cannot create the iceoryx2 node {name:?} (is /dev/shm writable?): {reason:?}")]
    Create {
        /// The node's name.
        name: &'static str,
        /// iceoryx2's reason.
        reason: NodeCreationFailure,
    },
}

/// The iceoryx2 configuration of every pmc process: the built-in defaults (root `/tmp/iceoryx2/`,
/// file prefix `iox2_`, shared memory in `/dev/shm`), never a config file found on the host, so
/// the planner and the executor always agree. Dead nodes are cleaned up explicitly by
/// [`open_node`] (to report the count) instead of silently on node creation.
fn ipc_config() -> Config {
    let mut config = Config::default();
    config.global.node.cleanup_dead_nodes_on_creation = false;
    config.global.node.cleanup_dead_nodes_on_destruction = true;
    config.global.service.cleanup_dead_nodes_on_open = true;
    config
}

/// The iceoryx2 root directory of every pmc process (`/tmp/iceoryx2/`): its owner is the
/// cell's user (docs/ipc.md, "Permissions").
pub fn ipc_root_dir() -> String {
    ipc_config().global.root_path().to_string()
}

/// Creates a node named `name` and removes the stale resources of dead nodes.
///
/// Refuses ([`NodeOpenError::Access`]) unless the iceoryx2 root directory belongs to this
/// process's user and nobody else may write it, checked before the node is created (for the
/// reason: iceoryx2 itself only reports an internal error when another user's directory denies
/// it) and again after (iceoryx2 creates a missing directory; it must then be ours).
pub(crate) fn open_node(
    name: &'static str,
) -> Result<(Node<PmcService>, IpcCleanup), NodeOpenError> {
    let config = ipc_config();
    let dir = config.global.root_path().to_string();
    let access = |reason| NodeOpenError::Access { name, reason };
    check_ipc_dir(&dir).map_err(access)?;
    let fail = |reason| NodeOpenError::Create { name, reason };
    // A `&'static str` of ours; an invalid one is a bug caught by the unit tests.
    let node_name = NodeName::new(name).map_err(|_| fail(NodeCreationFailure::InternalError))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .create::<PmcService>()
        .map_err(fail)?;
    check_ipc_dir(&dir).map_err(access)?;
    // Only where our own id decodes to our pid do the pids in other ids mean processes we can
    // look up (reap.rs).
    let own_pid = match node
        .id()
        .pid::<PmcService>()
        .map(|p| u32::try_from(p.value()))
    {
        Ok(Ok(pid)) => Some(pid),
        _ => None,
    };
    let nodes = format!("{dir}{}", config.global.node.directory);
    let nodes = std::path::Path::new(&nodes);
    let unfinished_tags = own_pid.map_or(0, |pid| remove_unfinished_tags(nodes, pid));
    let state = node.try_cleanup_dead_nodes();
    let abandoned = own_pid.map_or(0, |pid| reap_abandoned_nodes(nodes, pid));
    let cleanup = IpcCleanup {
        removed: state.cleanups,
        failed: state.failed_cleanups,
        abandoned,
        unfinished_tags,
    };
    Ok((node, cleanup))
}

/// `name` as an iceoryx2 [`ServiceName`]; names come from [`table_service_name`],
/// [`telemetry_service_name`] and [`control_service_name`], which keep them short and plain.
pub(crate) fn service_name(name: &str) -> Option<ServiceName> {
    ServiceName::new(name).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_names_and_service_names() {
        assert_eq!(table_service_name("vcan0").unwrap(), "pmc/vcan0/table");
        assert_eq!(
            telemetry_service_name("cell-2.a_b").unwrap(),
            "pmc/cell-2.a_b/telemetry"
        );
        for bad in [
            "",
            ".x",
            "a/b",
            "a b",
            "é",
            &"x".repeat(CELL_NAME_MAX_LEN + 1),
        ] {
            let e = table_service_name(bad).unwrap_err();
            assert!(e.to_string().contains("is not valid"), "{bad:?}: {e}");
        }
        assert_eq!(control_service_name("vcan0").unwrap(), "pmc/vcan0/control");
        assert!(control_service_name("a/b").is_err());
        assert!(check_cell_name(&"x".repeat(CELL_NAME_MAX_LEN)).is_ok());
        for name in [
            "pmc/vcan0/table",
            "pmc/vcan0/telemetry",
            "pmc/vcan0/control",
        ] {
            assert!(service_name(name).is_some());
        }
    }

    #[test]
    fn the_ipc_directory_must_be_the_processs_users_and_closed_to_others() {
        assert_eq!(ipc_dir_verdict(1000, 0o750, 1000), DirVerdict::Ours);
        assert_eq!(ipc_dir_verdict(1000, 0o700, 1000), DirVerdict::Ours);
        assert_eq!(ipc_dir_verdict(0, 0o750, 0), DirVerdict::Ours);
        // Another user's directory, whatever its mode; root is no exception.
        assert_eq!(ipc_dir_verdict(0, 0o750, 1000), DirVerdict::OtherOwner);
        assert_eq!(ipc_dir_verdict(1000, 0o777, 0), DirVerdict::OtherOwner);
        assert_eq!(ipc_dir_verdict(999, 0o1777, 1000), DirVerdict::OtherOwner);
        // Ours, but group or others may write it (and so replace its files).
        assert_eq!(
            ipc_dir_verdict(1000, 0o770, 1000),
            DirVerdict::WritableByOthers
        );
        assert_eq!(
            ipc_dir_verdict(1000, 0o1757, 1000),
            DirVerdict::WritableByOthers
        );
        let e = IpcAccessError::NotCellUser {
            dir: "/tmp/iceoryx2/".into(),
            owner: UserId {
                uid: 0,
                name: Some("root".into()),
            },
            me: UserId {
                uid: 999,
                name: None,
            },
        };
        assert_eq!(
            e.to_string(),
            "permission denied: the iceoryx2 directory /tmp/iceoryx2/ belongs to user root \
             (uid 0), the cell's user, and this process runs as uid 999; only the cell's user \
             may publish tables or connect to the executor (docs/ipc.md, Permissions)"
        );
    }

    #[test]
    fn this_processs_user_has_a_name_and_the_root_directory_is_the_default() {
        assert_eq!(ipc_root_dir(), "/tmp/iceoryx2/");
        let me = UserId::of(effective_uid());
        assert!(me.name.is_some(), "{me}");
        assert_eq!(
            UserId::of(u32::MAX - 7).to_string(),
            format!("uid {}", u32::MAX - 7)
        );
    }

    #[test]
    fn node_names_are_valid() {
        for name in [
            super::super::table_service::PLANNER_NODE,
            super::super::table_service::EXECUTOR_NODE,
            super::super::telemetry_service::PUBLISHER_NODE,
            super::super::telemetry_service::SUBSCRIBER_NODE,
            super::super::control_service::CONTROL_SERVER_NODE,
            super::super::control_service::CTL_NODE,
        ] {
            assert!(NodeName::new(name).is_ok(), "{name}");
        }
    }
}
