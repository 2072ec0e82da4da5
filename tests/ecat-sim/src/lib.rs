//! A simulated EtherCAT segment: three CiA 402 servo drives with the robot's plant behind them,
//! answering real EtherCAT frames on an Ethernet interface — the test tool that lets Trident's
//! EtherCAT master run on a veth pair in CI.
//!
//! It follows ETG.1000 (the datagram commands, working counters, the register map, the AL state
//! machine with its status codes, the SII EEPROM and its categories, sync managers in mailbox and
//! buffered mode, FMMUs, distributed-clock receive-time latching and system time, the
//! process-data watchdog; CoE SDO upload and download with aborts, ETG.1000.6) and CiA 402 (the
//! device state machine from the controlword, cyclic synchronous torque, the drive objects and
//! their PDO mapping rules). Each slave sets bit 1 of the frame's source MAC, as ESCs do.
//!
//! Faults to inject ([`SegmentFaults`]): lost frames, a pulled cable, corrupted working
//! counters, an axis in fault with a given 0x603F code, a frozen axis, a refused CiA 402
//! transition.
//!
//! # Layout
//! - [`frame`]: EtherCAT frames and datagrams through the slaves in bus order.
//! - [`esc`]: one slave controller's memory and register behaviour.
//! - [`sii`]: the EEPROM image.
//! - [`coe`]: the SDO server behind the mailbox.
//! - [`servo`]: the CiA 402 drive: object dictionary and state machine.
//! - [`segment`]: three drives, the plant, fault injection, the socket thread.
//! - [`socket`]: a raw `AF_PACKET` socket, optionally inside a network namespace.
//! - [`link`]: a veth pair with its far end in a namespace of its own, for tests.
//!
//! # Example
//! A frame through a segment without a socket: a broadcast read of the type register counts
//! the slaves in its working counter.
//! ```
//! use trident_ecat_sim::{Segment, SegmentConfig};
//! let mut segment = Segment::new(&SegmentConfig::robot("paper").unwrap()).unwrap();
//! let mut frame = vec![0xFF; 6];
//! frame.extend_from_slice(&[0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x88, 0xA4]);
//! frame.extend_from_slice(&(13u16 | 0x1000).to_le_bytes()); // EtherCAT header: 13 bytes
//! frame.extend_from_slice(&[7, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0]); // BRD 0x0000, 1 byte
//! let len = frame.len();
//! segment.handle(&mut frame, len).unwrap();
//! assert_eq!(u16::from_le_bytes([frame[len - 2], frame[len - 1]]), 3);
//! assert_eq!(frame[6], 0x12, "the slaves mark the source MAC");
//! ```

pub mod coe;
pub mod esc;
pub mod frame;
pub mod link;
pub mod segment;
pub mod servo;
pub mod sii;
pub mod socket;

pub use link::Link;
pub use segment::{RunningSegment, Segment, SegmentConfig, SegmentFaults, SegmentStats};
pub use servo::{Identity, ServoConfig, State402};
