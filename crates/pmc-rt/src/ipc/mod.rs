//! iceoryx2 services between the planner, the executor and the monitor (docs/ipc.md).
//!
//! Every service of a cell is named `pmc/<cell>/...` ([`cell_name`]: the cell's CAN interface):
//!
//! - `pmc/<cell>/table`, request-response: the planner's [`publish_table`] sends the exact
//!   bytes of a `.pmct` table; the executor's [`TableServer`] decodes them, checks them with
//!   [`validate_for_cell`](crate::table::validate_for_cell) and answers one [`TableReply`].
//! - `pmc/<cell>/telemetry`, publish-subscribe: [`TelemetryPublisher`] sends one
//!   [`TelemetrySample`] per cycle to any [`TelemetrySubscriber`]s; it never blocks on them.
//! - `pmc/<cell>/control`, request-response: `pmc ctl`'s [`send_control`] sends one
//!   [`ControlRequest`] (stop, resume, stop at cycle end, speed override); the executor's
//!   [`ControlServer`] checks it, relays it to the RT thread's control mailbox and answers one
//!   [`ControlReply`] with the RT thread's outcome.
//!
//! `table.rs` and `control.rs` are pure (the payload types; the telemetry sample's layout is
//! pmc-proto's, the table's checks against the cell pmc-table's); `node.rs`, `reap.rs`,
//! `table_service.rs`, `telemetry_service.rs` and `control_service.rs` are the edge that
//! touches shared memory.

mod control;
mod control_service;
mod node;
mod reap;
mod request_response;
mod table;
mod table_service;
mod telemetry_service;

pub use control::{
    CONTROL_DECISION_TIMEOUT_MS, CONTROL_IPC_SCHEMA_VERSION, CONTROL_REASON_LEN, ControlAnswer,
    ControlReply, ControlReplyCode, ControlRequest, path_state_name,
};
pub use control_service::{
    CONTROL_TIMEOUT_MS, ControlEvent, ControlReplyError, ControlSendError, ControlServer,
    ControlServerOpenError, send_control,
};

pub use node::{
    CELL_NAME_MAX_LEN, CellNameError, IPC_SERVICE_PREFIX, IpcAccessError, IpcCleanup,
    NodeOpenError, UserId, cell_name, check_cell_name, control_service_name, ipc_root_dir,
    table_service_name, telemetry_service_name,
};
pub use pmc_proto::telemetry::{TELEMETRY_SCHEMA_VERSION, TelemetrySample};
pub use request_response::ServerOpenError;
pub use table::{
    TABLE_IPC_SCHEMA_VERSION, TABLE_REASON_LEN, TableRejectCode, TableRejectReason, TableReply,
    TableRequestHeader,
};
pub use table_service::{
    PublishStep, TablePublishError, TableReplyError, TableServer, TableServerOpenError,
    publish_table, publish_table_with_progress,
};
pub use telemetry_service::{
    TELEMETRY_BUFFER_SAMPLES, TELEMETRY_MAX_SUBSCRIBERS, TelemetryOpenError, TelemetryPublishError,
    TelemetryPublisher, TelemetrySubscriber,
};
