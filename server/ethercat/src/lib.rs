//! # trident-ethercat
//!
//! Trident's EtherCAT master: three CiA 402 servo drives in cyclic synchronous torque (mode of
//! operation 10) behind the runtime's [`Drive`](trident_runtime::Drive) trait, on
//! [ethercrab](https://docs.rs/ethercrab) over a raw socket.
//!
//! Start-up discovers the slaves, reads each drive's identity (0x1000, 0x1018) and supported
//! modes (0x6502) and refuses clearly where the bus is not the configured one; maps the PDOs by
//! SDO in PRE-OP (RxPDO 0x1600: controlword, target torque, modes of operation; TxPDO 0x1A00:
//! statusword, position, velocity and torque actual, error code, modes display); reads the
//! rated torque (0x6076), encoder resolution (0x608F) and gear ratio (0x6091); sets each
//! drive's process-data watchdog; configures SYNC0 at the loop period where the drives have
//! distributed clocks; and goes to SAFE-OP, then OP. Each cycle is one exchange (see
//! [`drive`]'s docs for its order against `read` and `write`) with its working counter checked.
//!
//! # Layout
//! - [`config`]: the `[drive]` table, validated naming the key.
//! - [`pdo`]: the process data mapped on every drive, packed without allocation.
//! - [`scaling`]: increments and per-mille to joint radians and N·m.
//! - [`bus`]: ethercrab's main device, bring-up to OP and the exchange.
//! - [`scan`](mod@scan): what `trident drive scan` shows of every slave on a bus.
//! - [`drive`]: [`EthercatDrive`], the CiA 402 sequencing per axis and the faults.
//! - [`predictor`]: feedback carried from its latch to the cycle that uses it.
//! - [`phase_lock`]: the loop's deadlines steered to their phase on the drives' clock.
//! - [`frozen`]: a drive whose inputs stopped changing while its target moved.
//! - `keepalive`: the bus kept exchanging from start-up to the loop's first cycle.
//! - [`txrx`]: the TX/RX thread on a [`raw_socket`] (late frames are counted, not fatal).
//!
//! # Example
//! Converting one drive's inputs without a bus:
//! ```
//! use trident_ethercat::pdo::Inputs;
//! use trident_ethercat::scaling::AxisScaling;
//! use trident_runtime::Cia402State;
//!
//! let mut frame = [0u8; 15];
//! frame[0..2].copy_from_slice(&0x0237u16.to_le_bytes()); // operation enabled
//! frame[2..6].copy_from_slice(&1_638_400i32.to_le_bytes()); // a quarter joint turn
//! let inputs = Inputs::unpack(&frame).unwrap();
//! let axis = AxisScaling {
//!     counts_per_revolution: 131_072.0,
//!     gear_ratio: 50.0,
//!     rated_torque_nm: 0.64,
//!     direction: 1.0,
//!     zero_offset_rad: 0.0,
//! };
//! assert_eq!(Cia402State::from_statusword(inputs.statusword), Cia402State::OperationEnabled);
//! assert!((axis.angle_rad(inputs.position) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
//! ```

pub mod bus;
pub mod config;
pub mod deadline;
pub mod drive;
pub mod frozen;
mod keepalive;
pub mod pdo;
pub mod phase_lock;
pub mod predictor;
pub mod raw_socket;
pub mod scaling;
pub mod scan;
pub mod txrx;

pub use bus::BusError;
pub use config::{DriveConfig, DriveKind};
pub use drive::EthercatDrive;
pub use scan::{SlaveReport, scan};
