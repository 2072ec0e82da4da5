//! The bus: ethercrab's main device on a raw socket with its TX/RX thread, the bring-up of three
//! CiA 402 drives to OP (identity, modes, PDO mapping by SDO in PRE-OP, scalings, watchdog,
//! distributed clocks) and the per-cycle exchange; [`scan`](crate::scan) looks at a bus through
//! the same main device.

use std::sync::Arc;
use std::time::Duration;

use ethercrab::std::ethercat_now;
use ethercrab::subdevice_group::{DcConfiguration, HasDc, NoDc, Op, PreOp};
use ethercrab::{
    DcSync, MainDevice, MainDeviceConfig, PduStorage, RetryBehaviour, SubDeviceGroup, Timeouts,
};
use serde::Serialize;

use crate::config::{AxisConfig, DcMode, DriveConfig, IdentityMatch};
use crate::pdo::{self, RX_BYTES, TX_BYTES};
use crate::scaling::AxisScaling;
use crate::txrx::{TxRx, TxRxCounters};
use trident_runtime::RealtimeConfig;

/// Slaves a bus may have (Trident drives exactly its three; the room is for [`scan`](crate::scan)).
pub const MAX_SUBDEVICES: usize = 16;
/// Bytes of process data image.
pub const MAX_PDI: usize = 512;
const MAX_FRAMES: usize = 16;
const MAX_PDU_DATA: usize = PduStorage::element_size(1100);

type Storage = PduStorage<MAX_FRAMES, MAX_PDU_DATA>;
pub(crate) type Group<S, DC> =
    SubDeviceGroup<MAX_SUBDEVICES, MAX_PDI, ethercrab::DefaultLock, S, DC>;

/// Why the bus could not be used: the operator's explanation.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BusError {
    /// The raw socket could not be opened.
    #[error("cannot open EtherCAT interface {interface}: {reason}")]
    Interface {
        /// The interface.
        interface: String,
        /// Why (missing privileges are spelled out).
        reason: String,
    },
    /// Something on the bus failed or did not answer.
    #[error("{what}: {reason}")]
    Bus {
        /// What was being done.
        what: String,
        /// ethercrab's error.
        reason: String,
    },
    /// The bus is not what the configuration describes.
    #[error("{0}")]
    Refused(String),
}

pub(crate) fn bus_err(what: impl Into<String>) -> impl FnOnce(ethercrab::error::Error) -> BusError {
    let what = what.into();
    move |e| BusError::Bus {
        what,
        reason: e.to_string(),
    }
}

/// A drive's identity (0x1018).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Identity {
    /// 0x1018:1.
    pub vendor_id: u32,
    /// 0x1018:2.
    pub product_code: u32,
    /// 0x1018:3.
    pub revision: u32,
    /// 0x1018:4.
    pub serial: u32,
}

impl Identity {
    fn matches(&self, m: &IdentityMatch) -> bool {
        self.vendor_id == m.vendor_id
            && self.product_code == m.product_code
            && m.revision.is_none_or(|r| r == self.revision)
            && m.serial.is_none_or(|s| s == self.serial)
    }
}

impl std::fmt::Display for Identity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "vendor {:#010x}, product {:#010x}, revision {:#010x}, serial {}",
            self.vendor_id, self.product_code, self.revision, self.serial
        )
    }
}

/// Which bus position each configured axis is (pure: the configuration against the identities
/// found, in bus order). Every drive on the bus must be one of the axes.
pub fn resolve_axes(axes: &[AxisConfig], found: &[Identity]) -> Result<Vec<usize>, String> {
    if found.len() != axes.len() {
        return Err(format!(
            "found {} EtherCAT slaves, the configuration has {} axes (Trident drives a bus of \
             exactly its drives)",
            found.len(),
            axes.len()
        ));
    }
    let mut taken = vec![false; found.len()];
    let mut positions = vec![usize::MAX; axes.len()];
    // Fixed positions first, then identities, then the list order for the rest.
    for (i, a) in axes.iter().enumerate() {
        if let Some(p) = a.position {
            let p = p as usize;
            let Some(id) = found.get(p) else {
                return Err(format!("axis {i}: no drive at bus position {p}"));
            };
            if let Some(m) = &a.identity
                && !id.matches(m)
            {
                return Err(format!(
                    "axis {i}: the drive at bus position {p} is {id}, the configuration expects \
                     vendor {:#010x}, product {:#010x}{}{}",
                    m.vendor_id,
                    m.product_code,
                    m.revision
                        .map(|r| format!(", revision {r:#010x}"))
                        .unwrap_or_default(),
                    m.serial
                        .map(|s| format!(", serial {s}"))
                        .unwrap_or_default()
                ));
            }
            taken[p] = true;
            positions[i] = p;
        }
    }
    for (i, a) in axes.iter().enumerate() {
        if positions[i] != usize::MAX {
            continue;
        }
        if let Some(m) = &a.identity {
            let hits: Vec<usize> = (0..found.len())
                .filter(|&p| !taken[p] && found[p].matches(m))
                .collect();
            match hits.as_slice() {
                [p] => {
                    taken[*p] = true;
                    positions[i] = *p;
                }
                [] => {
                    return Err(format!(
                        "axis {i}: no drive on the bus has vendor {:#010x}, product {:#010x}{}",
                        m.vendor_id,
                        m.product_code,
                        m.serial
                            .map(|s| format!(", serial {s}"))
                            .unwrap_or_default()
                    ));
                }
                _ => {
                    return Err(format!(
                        "axis {i}: {} drives match its identity; add the serial or the position",
                        hits.len()
                    ));
                }
            }
        }
    }
    for i in 0..axes.len() {
        if positions[i] == usize::MAX {
            if taken[i] {
                return Err(format!(
                    "axis {i}: bus position {i} belongs to another axis; give its position or \
                     identity"
                ));
            }
            taken[i] = true;
            positions[i] = i;
        }
    }
    Ok(positions)
}

/// What start-up learned of one axis.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisSetup {
    /// Bus position.
    pub position: usize,
    /// The joint it turns.
    pub joint: usize,
    /// The conversion.
    pub scaling: AxisScaling,
    /// Its identity.
    pub identity: Identity,
}

/// The running bus.
pub struct Bus {
    maindevice: Option<Arc<MainDevice<'static>>>,
    group: Option<OpGroup>,
    txrx: Option<TxRx>,
    /// One entry per configured axis.
    pub axes: Vec<AxisSetup>,
    /// Whether SYNC0 runs at the loop period.
    pub distributed_clocks: bool,
    /// Working counter every exchange must return.
    pub expected_wkc: u16,
    /// What start-up found, a line each.
    pub details: Vec<String>,
    /// How long an exchange waits for its frame: the caller's thread gives up then.
    frame_timeout: Duration,
}

impl Bus {
    /// The TX/RX thread's counters (late frames among them).
    pub fn txrx_counters(&self) -> Option<Arc<TxRxCounters>> {
        self.txrx.as_ref().map(|t| t.counters.clone())
    }
}

enum OpGroup {
    Dc(Group<Op, HasDc>),
    Free(Group<Op, NoDc>),
}

/// One exchange's outcome.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Exchange {
    /// The working counter.
    pub working_counter: u16,
    /// Every slave reported OP.
    pub all_op: bool,
    /// DC: system time into the SYNC0 cycle [ns].
    pub dc_cycle_offset_ns: u64,
    /// The reference clock's system time as the frame passed it, with distributed clocks [ns].
    pub dc_system_time_ns: Option<u64>,
}

/// How the main device waits and retries: cyclic (`retries` 0, the configured frame timeout)
/// or a one-off look at the bus (`scan`: retried, and patient on a loaded machine).
#[derive(Debug, Clone, Copy)]
pub(crate) enum Use {
    Cyclic,
    Scan,
}

fn timeouts(config: &DriveConfig, what: Use) -> Timeouts {
    // Cyclic exchanges time out on the loop's own thread at `frame_timeout_s`
    // (crate::deadline); ethercrab's timer, fired from async-io's thread, is a backstop behind
    // it (and what the SDO transfers of bring-up wait on).
    let pdu_s = match what {
        Use::Cyclic => (4.0 * config.frame_timeout_s).max(0.05),
        Use::Scan => config.frame_timeout_s.max(0.05),
    };
    Timeouts {
        pdu: Duration::from_secs_f64(pdu_s),
        state_transition: Duration::from_secs(5),
        wait_loop_delay: Duration::from_millis(1),
        mailbox_echo: Duration::from_millis(200),
        mailbox_response: Duration::from_millis(1000),
        ..Timeouts::default()
    }
}

fn open(
    interface: &str,
    config: &DriveConfig,
    what: Use,
    realtime: Option<RealtimeConfig>,
) -> Result<(Arc<MainDevice<'static>>, TxRx), BusError> {
    // One storage per bus brought up, for the process's life (a few tens of KiB): ethercrab
    // needs it 'static, and a server brings its bus up once.
    let storage: &'static Storage = Box::leak(Box::new(Storage::new()));
    let (tx, rx, pdu_loop) = storage.try_split().map_err(|_| BusError::Bus {
        what: "PDU storage".into(),
        reason: "already split".into(),
    })?;
    let txrx = TxRx::spawn(interface, tx, rx, realtime).map_err(|e| BusError::Interface {
        interface: interface.into(),
        reason: if e.kind() == std::io::ErrorKind::PermissionDenied {
            "permission denied: raw sockets need root or CAP_NET_RAW (e.g. `sudo setcap \
             cap_net_raw+ep $(command -v trident)`)"
                .into()
        } else {
            e.to_string()
        },
    })?;
    let maindevice = Arc::new(MainDevice::new(
        pdu_loop,
        timeouts(config, what),
        MainDeviceConfig {
            dc_static_sync_iterations: 1000,
            // A cyclic frame is never sent again: a lost one is counted, and the next cycle
            // sends fresh outputs (a retry would hold the loop for a whole frame timeout more).
            // Bring-up retries as a whole instead (`drive.startup_attempts`).
            retry_behaviour: match what {
                Use::Cyclic => RetryBehaviour::None,
                Use::Scan => RetryBehaviour::Count(3),
            },
        },
    ));
    Ok((maindevice, txrx))
}

/// Discover the slaves on `interface` as one group, in PRE-OP (bring-up and the scan alike).
pub(crate) async fn discover(
    md: &MainDevice<'static>,
    interface: &str,
) -> Result<Group<PreOp, NoDc>, BusError> {
    md.init_single_group::<MAX_SUBDEVICES, MAX_PDI>(ethercat_now)
        .await
        .map_err(bus_err(format!(
            "discovering the EtherCAT bus on {interface}"
        )))
}

pub(crate) async fn read_identity<S: std::ops::Deref<Target = ethercrab::SubDevice>>(
    sd: &ethercrab::SubDeviceRef<'_, S>,
    position: usize,
) -> Result<(Identity, u32), BusError> {
    let what = |o: &str| format!("reading {o} of the drive at bus position {position}");
    let device_type: u32 = sd
        .sdo_read(0x1000, 0)
        .await
        .map_err(bus_err(what("0x1000")))?;
    let mut v = [0u32; 4];
    for (i, slot) in v.iter_mut().enumerate() {
        *slot = sd
            .sdo_read(0x1018, i as u8 + 1)
            .await
            .map_err(bus_err(what("0x1018")))?;
    }
    Ok((
        Identity {
            vendor_id: v[0],
            product_code: v[1],
            revision: v[2],
            serial: v[3],
        },
        device_type,
    ))
}

async fn write_mapping<S: std::ops::Deref<Target = ethercrab::SubDevice>>(
    sd: &ethercrab::SubDeviceRef<'_, S>,
    assign: u16,
    pdo: u16,
    entries: &[pdo::MappedObject],
    position: usize,
) -> Result<(), BusError> {
    let what = |o: u16| {
        format!("mapping PDO {pdo:#06x} of the drive at bus position {position} (object {o:#06x})")
    };
    sd.sdo_write(assign, 0, 0u8)
        .await
        .map_err(bus_err(what(assign)))?;
    sd.sdo_write(pdo, 0, 0u8)
        .await
        .map_err(bus_err(what(pdo)))?;
    for (i, e) in entries.iter().enumerate() {
        sd.sdo_write(pdo, i as u8 + 1, pdo::mapping_entry(*e))
            .await
            .map_err(bus_err(what(pdo)))?;
    }
    sd.sdo_write(pdo, 0, entries.len() as u8)
        .await
        .map_err(bus_err(what(pdo)))?;
    sd.sdo_write(assign, 1, pdo)
        .await
        .map_err(bus_err(what(assign)))?;
    sd.sdo_write(assign, 0, 1u8)
        .await
        .map_err(bus_err(what(assign)))?;
    Ok(())
}

/// Read `index:sub` as u32, `None` when the drive does not have it.
pub(crate) async fn optional_u32<S: std::ops::Deref<Target = ethercrab::SubDevice>>(
    sd: &ethercrab::SubDeviceRef<'_, S>,
    index: u16,
    sub: u8,
) -> Option<u32> {
    sd.sdo_read::<u32>(index, sub).await.ok()
}

async fn scaling<S: std::ops::Deref<Target = ethercrab::SubDevice>>(
    sd: &ethercrab::SubDeviceRef<'_, S>,
    axis: &AxisConfig,
    i: usize,
    use_velocity_actual: bool,
) -> Result<AxisScaling, BusError> {
    let ratio = |a: Option<u32>, b: Option<u32>| match (a, b) {
        (Some(a), Some(b)) if a > 0 && b > 0 => Some(a as f64 / b as f64),
        _ => None,
    };
    let counts = ratio(
        optional_u32(sd, 0x608F, 1).await,
        optional_u32(sd, 0x608F, 2).await,
    );
    let gear = ratio(
        optional_u32(sd, 0x6091, 1).await,
        optional_u32(sd, 0x6091, 2).await,
    );
    let rated = optional_u32(sd, 0x6076, 0)
        .await
        .filter(|&t| t > 0)
        .map(|t| t as f64 * 1e-3);
    let feed = ratio(
        optional_u32(sd, 0x6092, 1).await,
        optional_u32(sd, 0x6092, 2).await,
    );
    let units = SiUnits {
        position: optional_u32(sd, 0x60A8, 0).await,
        velocity: optional_u32(sd, 0x60A9, 0).await,
    };
    check_si_units(i, units, use_velocity_actual)?;
    let pick = |name: &str,
                object: &str,
                configured: Option<f64>,
                read: Option<f64>,
                tolerance: f64| {
        match (configured, read) {
            (Some(c), Some(r)) if ((c - r) / r).abs() > tolerance => {
                Err(BusError::Refused(format!(
                    "axis {i}: `drive.axes[{i}].{name}` is {c} but the drive's {object} says {r}"
                )))
            }
            (Some(c), _) => Ok(c),
            (None, Some(r)) => Ok(r),
            (None, None) => Err(BusError::Refused(format!(
                "axis {i}: the drive has no {object}; set `drive.axes[{i}].{name}`"
            ))),
        }
    };
    Ok(AxisScaling {
        counts_per_revolution: pick(
            "counts_per_revolution",
            "0x608F (position encoder resolution)",
            axis.counts_per_revolution.map(f64::from),
            counts,
            1e-9,
        )?,
        gear_ratio: pick(
            "gear_ratio",
            "0x6091 (gear ratio)",
            axis.gear_ratio,
            gear,
            1e-9,
        )?,
        rated_torque_nm: pick(
            "rated_torque_nm",
            "0x6076 (motor rated torque)",
            axis.rated_torque_nm,
            rated,
            1e-3,
        )?,
        direction: axis.direction as f64,
        zero_offset_rad: axis.zero_offset_rad,
    })
    .and_then(|scaling| {
        check_factor_group(i, &scaling, feed)?;
        Ok(scaling)
    })
}

/// A drive's SI units (CiA 402 0x60A8 position, 0x60A9 velocity; ETG.6010's coding: prefix
/// exponent in bits 31–24, unit in 23–16, time denominator in 15–8), where it has them.
#[derive(Debug, Clone, Copy, Default)]
pub struct SiUnits {
    /// 0x60A8.
    pub position: Option<u32>,
    /// 0x60A9.
    pub velocity: Option<u32>,
}

/// 0x60A8 for increments (prefix 10⁰, unit 0xB5 "inc"), as the scaling takes position actual.
pub const SI_POSITION_INCREMENTS: u32 = 0x00B5_0000;
/// 0x60A9 for increments per second (denominator 0x03: second), as the scaling takes 0x606C.
pub const SI_VELOCITY_INCREMENTS_PER_S: u32 = 0x00B5_0300;

/// The scaling takes position actual (0x6064) in increments and velocity actual (0x606C) in
/// increments per second: a drive whose SI units say otherwise (a Nanotec's default 0x60A9 is
/// rev/min, 0x00B44700) would be read wrong by that factor. Position is checked always, velocity
/// only where the loop uses the drive's velocity (`drive.use_velocity_actual`). A drive without
/// the objects is taken at its word (most have none).
pub fn check_si_units(i: usize, units: SiUnits, use_velocity_actual: bool) -> Result<(), BusError> {
    let refuse = |object: &str, read: u32, want: u32, what: &str| {
        Err(BusError::Refused(format!(
            "axis {i}: the drive's {object} is {read:#010x}, not {want:#010x} ({what}) as \
             Trident's scaling takes it; set {object} to {want:#010x} on the drive"
        )))
    };
    match units.position {
        Some(read) if read != SI_POSITION_INCREMENTS => refuse(
            "SI unit position 0x60A8",
            read,
            SI_POSITION_INCREMENTS,
            "increments",
        ),
        _ => match units.velocity {
            Some(read) if use_velocity_actual && read != SI_VELOCITY_INCREMENTS_PER_S => refuse(
                "SI unit velocity 0x60A9",
                read,
                SI_VELOCITY_INCREMENTS_PER_S,
                "increments per second",
            ),
            _ => Ok(()),
        },
    }
}

/// The scaling takes position actual (0x6064) in encoder increments, 0x608F × 0x6091 per
/// shaft revolution: a drive whose feed constant (0x6092, position units per shaft revolution)
/// says otherwise reports position in user units (CiA 402's position factor is not 1), and
/// every angle would be off by that factor. Refused, naming the values.
pub fn check_factor_group(
    i: usize,
    scaling: &AxisScaling,
    feed: Option<f64>,
) -> Result<(), BusError> {
    let increments = scaling.counts_per_revolution * scaling.gear_ratio;
    match feed {
        Some(feed) if ((feed - increments) / increments).abs() > 1e-9 => {
            Err(BusError::Refused(format!(
                "axis {i}: the drive's feed constant 0x6092 is {feed} position units per shaft \
                 revolution, so its position actual (0x6064) is not in encoder increments \
                 ({increments} per shaft revolution: 0x608F × 0x6091) as Trident's scaling \
                 takes it; set 0x6092 to {increments}:1 on the drive (a position factor of 1)"
            )))
        }
        _ => Ok(()),
    }
}

impl Bus {
    /// Bring the bus on `config.interface` up to OP with the loop's `period_s`, each drive's
    /// own torque limit (0x6072) set from `torque_limit_nm` at its joint; torque stays off
    /// (controlwords 0 until the drive is enabled). The TX/RX thread gets the loop's
    /// scheduling `realtime`.
    pub fn start(
        config: &DriveConfig,
        period_s: f64,
        torque_limit_nm: f64,
        realtime: &RealtimeConfig,
    ) -> Result<Self, BusError> {
        let (mut bus, md, interface) = Bus::open(config, Use::Cyclic, Some(*realtime))?;
        if let Some(granted) = bus.txrx.as_ref().and_then(|t| t.realtime.clone()) {
            bus.details.push(format!("TX/RX thread: {granted}"));
        }
        futures_lite::future::block_on(bus.bring_up(
            &md,
            config,
            period_s,
            torque_limit_nm,
            &interface,
        ))?;
        Ok(bus)
    }

    /// The main device on `config.interface` with its TX/RX thread, nothing discovered yet.
    pub(crate) fn open(
        config: &DriveConfig,
        what: Use,
        realtime: Option<RealtimeConfig>,
    ) -> Result<(Self, Arc<MainDevice<'static>>, String), BusError> {
        let interface = config.interface.clone().unwrap_or_default();
        let (md, txrx) = open(&interface, config, what, realtime)?;
        let bus = Bus {
            maindevice: Some(md.clone()),
            group: None,
            txrx: Some(txrx),
            axes: Vec::new(),
            distributed_clocks: false,
            expected_wkc: 0,
            details: Vec::new(),
            frame_timeout: Duration::from_secs_f64(config.frame_timeout_s),
        };
        Ok((bus, md, interface))
    }

    async fn bring_up(
        &mut self,
        md: &MainDevice<'static>,
        config: &DriveConfig,
        period_s: f64,
        torque_limit_nm: f64,
        interface: &str,
    ) -> Result<(), BusError> {
        let mut group = discover(md, interface).await?;
        let mut identities = Vec::new();
        for (p, sd) in group.iter(md).enumerate() {
            let (identity, device_type) = read_identity(&sd, p).await?;
            if device_type & 0xFFFF != 0x0192 {
                return Err(BusError::Refused(format!(
                    "the slave at bus position {p} ({}, {identity}) is not a CiA 402 drive \
                     (device type 0x1000 = {device_type:#010x})",
                    sd.name()
                )));
            }
            identities.push(identity);
        }
        let positions = resolve_axes(&config.axes, &identities).map_err(BusError::Refused)?;
        let all_dc = group.iter(md).all(|sd| sd.dc_support().any());
        let use_dc = match config.dc {
            DcMode::Off => false,
            DcMode::On if !all_dc => {
                return Err(BusError::Refused(
                    "drive.dc = \"on\" but a drive on the bus has no distributed clocks".into(),
                ));
            }
            DcMode::On => true,
            DcMode::Auto => all_dc,
        };
        self.details.push(if use_dc {
            format!("distributed clocks: SYNC0 every {:.3} ms", period_s * 1e3)
        } else if all_dc {
            "distributed clocks: off by configuration (free run)".into()
        } else {
            "distributed clocks: not supported by every drive (free run)".into()
        });
        let (divider, watchdog) = config.watchdog_registers();
        let mut setups = Vec::new();
        for (p, mut sd) in group.iter_mut(md).enumerate() {
            let i = positions
                .iter()
                .position(|&q| q == p)
                .expect("every bus position is an axis");
            let axis = &config.axes[i];
            let modes: u32 = sd.sdo_read(0x6502, 0).await.map_err(bus_err(format!(
                "reading 0x6502 (supported modes) at bus position {p}"
            )))?;
            if modes & (1 << 9) == 0 {
                return Err(BusError::Refused(format!(
                    "axis {i}: the drive at bus position {p} ({}) does not offer cyclic \
                     synchronous torque (0x6502 = {modes:#010x})",
                    identities[p]
                )));
            }
            write_mapping(&sd, pdo::RX_ASSIGN, pdo::RX_PDO, &pdo::RX_MAPPING, p).await?;
            write_mapping(&sd, pdo::TX_ASSIGN, pdo::TX_PDO, &pdo::TX_MAPPING, p).await?;
            sd.sdo_write(0x6060, 0, 10i8)
                .await
                .map_err(bus_err(format!(
                    "setting CST (0x6060 = 10) at bus position {p}"
                )))?;
            let scaling = scaling(&sd, axis, i, config.use_velocity_actual).await?;
            let max_torque = max_torque_permille(torque_limit_nm, scaling.nm_per_permille());
            sd.sdo_write(0x6072, 0, max_torque)
                .await
                .map_err(bus_err(format!(
                    "setting the drive's max torque (0x6072 = {max_torque} ‰) at bus position {p}"
                )))?;
            // The drive's own reactions, so that it ends as Trident would (torque off) when
            // Trident cannot act: optional objects, reported where a drive lacks one.
            for (index, value, what) in DRIVE_REACTIONS {
                if sd.sdo_write(index, 0, value).await.is_err() {
                    self.details.push(format!(
                        "axis {i}: {what} ({index:#06x}) not settable: the drive's own default applies"
                    ));
                }
            }
            sd.register_write(0x0400u16, divider)
                .await
                .map_err(bus_err("setting the watchdog divider"))?;
            sd.register_write(0x0420u16, watchdog)
                .await
                .map_err(bus_err("setting the process-data watchdog"))?;
            if use_dc {
                sd.set_dc_sync(DcSync::Sync0);
            }
            self.details.push(format!(
                "axis {i} → joint {}: bus position {p}, {} ({}), {} counts/rev, gear {}, rated \
                 {:.3} N·m, direction {:+}, max torque {max_torque} ‰",
                axis.joint,
                sd.name(),
                identities[p],
                scaling.counts_per_revolution,
                scaling.gear_ratio,
                scaling.rated_torque_nm,
                axis.direction
            ));
            setups.push(AxisSetup {
                position: p,
                joint: axis.joint,
                scaling,
                identity: identities[p],
            });
        }
        // In the configuration's axis order.
        setups.sort_by_key(|a: &AxisSetup| positions.iter().position(|&q| q == a.position));
        self.axes = setups;
        let group = group
            .into_pre_op_pdi(md)
            .await
            .map_err(bus_err("configuring the process data (PRE-OP)"))?;
        let mut expected = 0;
        for sd in group.iter(md) {
            let io = sd.io_raw();
            let (inputs, outputs) = (io.inputs().len(), io.outputs().len());
            if inputs < TX_BYTES || outputs < RX_BYTES {
                return Err(BusError::Refused(format!(
                    "the drive at {:#06x} mapped {inputs} input and {outputs} output bytes, \
                     Trident needs {TX_BYTES} and {RX_BYTES}",
                    sd.configured_address()
                )));
            }
            expected += 3;
        }
        self.expected_wkc = expected;
        let period = Duration::from_secs_f64(period_s);
        self.group = Some(if use_dc {
            let group = group
                .configure_dc_sync(
                    md,
                    DcConfiguration {
                        start_delay: Duration::from_millis(100),
                        sync0_period: period,
                        sync0_shift: Duration::ZERO,
                    },
                )
                .await
                .map_err(bus_err("configuring SYNC0"))?;
            let group = group
                .into_safe_op(md)
                .await
                .map_err(bus_err("PRE-OP → SAFE-OP"))?;
            OpGroup::Dc(group.into_op(md).await.map_err(bus_err("SAFE-OP → OP"))?)
        } else {
            let group = group
                .into_safe_op(md)
                .await
                .map_err(bus_err("PRE-OP → SAFE-OP"))?;
            OpGroup::Free(group.into_op(md).await.map_err(bus_err("SAFE-OP → OP"))?)
        });
        self.distributed_clocks = use_dc;
        Ok(())
    }

    /// One process-data exchange: `outputs` out (per bus position), `inputs` back.
    pub fn exchange(
        &self,
        outputs: &[[u8; RX_BYTES]; 3],
        inputs: &mut [[u8; TX_BYTES]; 3],
    ) -> Result<Exchange, ethercrab::error::Error> {
        let md: &MainDevice<'_> = self
            .maindevice
            .as_deref()
            .ok_or(ethercrab::error::Error::Internal)?;
        macro_rules! run {
            ($group:expr, $txrx:ident, $offset:expr, $time:expr) => {{
                let group = $group;
                for (p, out) in outputs.iter().enumerate() {
                    let sd = group.subdevice(md, p)?;
                    sd.outputs_raw_mut()[..RX_BYTES].copy_from_slice(out);
                }
                let deadline = std::time::Instant::now() + self.frame_timeout;
                let Some(response) = crate::deadline::block_on_until(group.$txrx(md), deadline)
                else {
                    if let Some(t) = &self.txrx {
                        t.counters
                            .timed_out_on_caller
                            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    }
                    return Err(ethercrab::error::Error::Timeout(
                        ethercrab::error::TimeoutError::Pdu,
                    ));
                };
                let response = response?;
                for (p, input) in inputs.iter_mut().enumerate() {
                    let sd = group.subdevice(md, p)?;
                    input.copy_from_slice(&sd.inputs_raw()[..TX_BYTES]);
                }
                Exchange {
                    working_counter: response.working_counter,
                    all_op: response.all_op(),
                    dc_cycle_offset_ns: $offset(&response),
                    dc_system_time_ns: $time(&response),
                }
            }};
        }
        Ok(
            match self
                .group
                .as_ref()
                .ok_or(ethercrab::error::Error::Internal)?
            {
                OpGroup::Dc(g) => {
                    run!(
                        g,
                        tx_rx_dc,
                        |r: &ethercrab::TxRxResponse<
                            MAX_SUBDEVICES,
                            ethercrab::subdevice_group::CycleInfo,
                        >| r.extra.cycle_start_offset.as_nanos() as u64,
                        |r: &ethercrab::TxRxResponse<
                            MAX_SUBDEVICES,
                            ethercrab::subdevice_group::CycleInfo,
                        >| Some(r.extra.dc_system_time)
                    )
                }
                OpGroup::Free(g) => run!(
                    g,
                    tx_rx,
                    |_r: &ethercrab::TxRxResponse<MAX_SUBDEVICES>| 0u64,
                    |_r: &ethercrab::TxRxResponse<MAX_SUBDEVICES>| None
                ),
            },
        )
    }

    /// Ask every drive that left OP (its process-data watchdog expired, say, and it went to
    /// SAFE-OP with an error) to go back to OP, acknowledging the error. A drive that fell back
    /// further (PRE-OP, INIT: a power cycle) needs the bus brought up again.
    pub fn recover_op(&self) -> Result<(), ethercrab::error::Error> {
        let md: &MainDevice<'_> = self
            .maindevice
            .as_deref()
            .ok_or(ethercrab::error::Error::Internal)?;
        macro_rules! recover {
            ($group:expr) => {{
                for sd in $group.iter(md) {
                    let status: u16 = futures_lite::future::block_on(sd.register_read(0x0130u16))?;
                    if status != 0x0008 {
                        // AL control: OP with the error acknowledged.
                        futures_lite::future::block_on(sd.register_write(0x0120u16, 0x0018u16))?;
                    }
                }
                Ok(())
            }};
        }
        match self
            .group
            .as_ref()
            .ok_or(ethercrab::error::Error::Internal)?
        {
            OpGroup::Dc(g) => recover!(g),
            OpGroup::Free(g) => recover!(g),
        }
    }

    /// Take the bus back to INIT and close it.
    pub fn stop(&mut self) {
        if let (Some(group), Some(md)) = (self.group.take(), self.maindevice.as_deref()) {
            let down = async {
                match group {
                    OpGroup::Dc(g) => {
                        let g = g.into_safe_op(md).await?;
                        g.into_pre_op(md).await?.into_init(md).await.map(|_| ())
                    }
                    OpGroup::Free(g) => {
                        let g = g.into_safe_op(md).await?;
                        g.into_pre_op(md).await?.into_init(md).await.map(|_| ())
                    }
                }
            };
            if let Err(e) = futures_lite::future::block_on(down) {
                tracing::warn!(error = %e, "EtherCAT bus did not reach INIT cleanly");
            }
        }
        self.close();
    }

    pub(crate) fn close(&mut self) {
        if let Some(md) = self.maindevice.take()
            && let Ok(md) = Arc::try_unwrap(md)
        {
            // SAFETY: the group is gone (taken above or never built) and this call is the last
            // use of the main device; no frame is in flight since every exchange is awaited.
            #[allow(unsafe_code)]
            let _ = unsafe { md.release_all() };
        }
        if let Some(mut t) = self.txrx.take() {
            t.stop();
        }
    }
}

impl Drop for Bus {
    fn drop(&mut self) {
        self.close();
    }
}

/// The drive's own reactions Trident sets (CiA 402 option codes), each with why:
/// - 0x605A quick stop option 2: a quick stop brakes on the quick-stop ramp and ends in
///   "switch on disabled" (torque off), as Trident's own stop ends;
/// - 0x605E fault reaction option 0: a drive fault disables the power stage at once, torque off
///   (Trident's reaction to a drive fault);
/// - 0x6007 abort connection option 1: losing the master (the frames stop) is a drive fault,
///   so 0x605E applies: torque off, and the fault stays latched until the operator's reset.
pub const DRIVE_REACTIONS: [(u16, i16, &str); 3] = [
    (0x605A, 2, "quick stop option code"),
    (0x605E, 0, "fault reaction option code"),
    (0x6007, 1, "abort connection option code"),
];

/// 0x6072 (max torque, per mille of the rated torque) for `limit_nm` at the joint, with
/// `nm_per_permille` joint N·m per per mille: rounded up, so the drive never clips below the
/// limit Trident enforces itself, and at least 1 ‰.
pub fn max_torque_permille(limit_nm: f64, nm_per_permille: f64) -> u16 {
    let permille = (limit_nm / nm_per_permille.abs()).ceil();
    if permille.is_finite() {
        permille.clamp(1.0, u16::MAX as f64) as u16
    } else {
        u16::MAX
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_feed_constant_that_is_not_the_increments_per_revolution_is_refused() {
        let scaling = crate::scaling::AxisScaling {
            counts_per_revolution: 131_072.0,
            gear_ratio: 50.0,
            rated_torque_nm: 0.64,
            direction: 1.0,
            zero_offset_rad: 0.0,
        };
        assert!(
            super::check_factor_group(0, &scaling, None).is_ok(),
            "no factor group"
        );
        assert!(super::check_factor_group(0, &scaling, Some(6_553_600.0)).is_ok());
        let e = super::check_factor_group(2, &scaling, Some(360_000.0)).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("axis 2") && text.contains("6553600:1"),
            "{text}"
        );
    }

    #[test]
    fn si_units_other_than_increments_are_refused() {
        use super::{SiUnits, check_si_units};
        assert!(check_si_units(0, SiUnits::default(), true).is_ok(), "none");
        let ours = SiUnits {
            position: Some(0x00B5_0000),
            velocity: Some(0x00B5_0300),
        };
        assert!(check_si_units(0, ours, true).is_ok());
        // Tenths of a degree (prefix 10⁻¹, unit 0x41 degree).
        let degrees = SiUnits {
            position: Some(0xFF41_0000),
            ..ours
        };
        let text = check_si_units(1, degrees, false).unwrap_err().to_string();
        assert!(
            text.contains("axis 1") && text.contains("0x60A8 is 0xff410000"),
            "{text}"
        );
        // rev/min velocity: refused only where the loop uses the drive's velocity.
        let rpm = SiUnits {
            velocity: Some(0x00B4_4700),
            ..ours
        };
        assert!(check_si_units(2, rpm, false).is_ok());
        let text = check_si_units(2, rpm, true).unwrap_err().to_string();
        assert!(
            text.contains("0x60A9 is 0x00b44700") && text.contains("0x00b50300"),
            "{text}"
        );
    }

    #[test]
    fn the_drives_max_torque_is_the_limit_rounded_up() {
        // 2 N·m rated, gear 10: 0.02 N·m at the joint per per mille.
        let nm_per_permille = -2.0 * 10.0 / 1000.0;
        assert_eq!(max_torque_permille(30.0, nm_per_permille), 1500);
        assert_eq!(max_torque_permille(30.001, nm_per_permille), 1501);
        assert_eq!(max_torque_permille(0.0, nm_per_permille), 1);
        assert_eq!(max_torque_permille(1e9, nm_per_permille), u16::MAX);
        assert_eq!(max_torque_permille(30.0, 0.0), u16::MAX);
    }

    use super::*;

    fn id(serial: u32) -> Identity {
        Identity {
            vendor_id: 0xE51,
            product_code: 0x402,
            revision: 1,
            serial,
        }
    }

    fn by_serial(serial: u32) -> Option<IdentityMatch> {
        Some(IdentityMatch {
            vendor_id: 0xE51,
            product_code: 0x402,
            revision: None,
            serial: Some(serial),
        })
    }

    #[test]
    fn axes_resolve_by_position_identity_or_order() {
        let found = [id(7), id(8), id(9)];
        let mut axes = crate::config::DriveConfig::default().axes;
        assert_eq!(resolve_axes(&axes, &found).unwrap(), vec![0, 1, 2]);
        axes[0].identity = by_serial(9);
        axes[2].position = Some(0);
        // axis 2 takes position 0, axis 0 finds serial 9 at 2, axis 1 takes its own index.
        assert_eq!(resolve_axes(&axes, &found).unwrap(), vec![2, 1, 0]);
        axes[2].identity = by_serial(8);
        let e = resolve_axes(&axes, &found).unwrap_err();
        assert!(e.contains("axis 2") && e.contains("serial 8"), "{e}");
        let e = resolve_axes(&axes, &found[..2]).unwrap_err();
        assert!(e.contains("found 2 EtherCAT slaves"), "{e}");
        let mut axes = crate::config::DriveConfig::default().axes;
        axes[1].identity = by_serial(1);
        assert!(
            resolve_axes(&axes, &found)
                .unwrap_err()
                .contains("no drive on the bus")
        );
    }
}
