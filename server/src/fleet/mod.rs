//! Fleets: every Trident on a Zenoh bus, and the page that finds them, watches them and stops
//! them (`trident fleet`).
//!
//! # Layout
//! - [`wire`]: what travels on the bus (the cycle batches' binary layout, the status, the
//!   commands and their replies), pure.
//! - [`bus`]: the Zenoh session's configuration and the keys.
//! - [`seal`]: the fleet key: requests and replies signed, everything published sealed.
//! - [`node`]: the robot's side, in `trident serve` (`[fleet]`): its own threads publish and
//!   answer; the control thread never waits for them.
//! - [`page`]: the fleet page's side: its session (a router by default), the robots it follows,
//!   its HTTP API and page.
//! - [`FleetStats`]: what the robot's node has done, for `/metrics`.
//!
//! # Keys
//! | key | what |
//! | --- | --- |
//! | `trident/<robot>` | liveliness token: the robot is alive |
//! | `trident/<robot>/cycles` | every cycle, in batches ([`wire`]) |
//! | `trident/<robot>/status` | [`wire::Status`], JSON, 10 Hz |
//! | `trident/<robot>/events` | the dashboard stream's events, JSON, with `robot` |
//! | `trident/<robot>/info` | queryable: robot, controller and bounds, trajectory, cycle layout |
//! | `trident/<robot>/runs` | queryable: the run list (`?offset=…;limit=…`) |
//! | `trident/<robot>/cmd/stop`, `…/cmd/estop` | queryable: [`wire::CommandRequest`] → [`wire::CommandReply`] |
//!
//! A command to `trident/*/cmd/stop` reaches every robot; the query's target must be *all*
//! queryables (Zenoh's default is the best matching one).
//!
//! # Example
//! ```
//! use trident::fleet::wire::{BatchHeader, BatchWriter, decode_batch};
//! use trident::run_row::RunRow;
//! use trident_runtime::Sample;
//!
//! let mut batch = BatchWriter::with_capacity(5);
//! for seq in 1..=5 {
//!     batch.push(&RunRow::from_sample(&Sample { seq, ..Sample::default() }));
//! }
//! let bytes = batch.finish(BatchHeader::default()).to_vec();
//! let (header, rows) = decode_batch(&bytes).unwrap();
//! assert_eq!(header.rows, 5);
//! assert_eq!(rows[4].seq, 5);
//! ```

pub mod bus;
pub mod node;
pub mod page;
pub mod seal;
pub mod wire;

use std::sync::atomic::AtomicU64;

/// What a robot's fleet node has done, readable from any thread (for `/metrics`, the tests and
/// `scripts/fleet-bench`).
#[derive(Debug, Default)]
pub struct FleetStats {
    /// 1 while the session has a router or a peer, else 0.
    pub connected: AtomicU64,
    /// Times the bus was lost after it had been reached.
    pub disconnections: AtomicU64,
    /// Cycles sent on `trident/<robot>/cycles`.
    pub cycles_published: AtomicU64,
    /// Batches sent (each one message).
    pub batches_published: AtomicU64,
    /// Cycles not sent: read while the bus was not reachable, or refused by the session.
    pub cycles_dropped: AtomicU64,
    /// Cycles the fleet thread did not read before the sample ring overwrote them.
    pub cycles_lost_in_ring: AtomicU64,
    /// Status messages sent.
    pub status_published: AtomicU64,
    /// Events sent.
    pub events_published: AtomicU64,
    /// Status messages and events not sent (no bus, or refused).
    pub messages_dropped: AtomicU64,
    /// Queries answered (`info`, `runs`).
    pub queries_answered: AtomicU64,
    /// Bus commands the loop took.
    pub commands_accepted: AtomicU64,
    /// Bus commands refused (bad token or body, the loop not answering).
    pub commands_refused: AtomicU64,
    /// The fleet thread's CPU time since it started [ns].
    pub thread_cpu_ns: AtomicU64,
}
