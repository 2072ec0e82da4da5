//! The bus scan behind `trident drive scan`: every slave on the interface with its identity,
//! supported modes, AL state, distributed clocks and assigned PDOs, read in PRE-OP without
//! mapping anything; the bus is left in INIT.

use ethercrab::SubDeviceState;
use serde::Serialize;

use crate::bus::{Bus, BusError, Identity, Use, discover, optional_u32, read_identity};
use crate::config::DriveConfig;
use crate::pdo;

/// One slave as `trident drive scan` shows it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SlaveReport {
    /// Bus position.
    pub position: usize,
    /// Configured station address.
    pub address: u16,
    /// Name from the SII.
    pub name: String,
    /// 0x1018, where the slave has CoE.
    pub identity: Option<Identity>,
    /// 0x1000.
    pub device_type: Option<u32>,
    /// 0x6502.
    pub supported_modes: Option<u32>,
    /// Whether 0x6502 offers cyclic synchronous torque.
    pub cst: bool,
    /// AL state (`PRE-OP` after a scan).
    pub state: String,
    /// Distributed clocks.
    pub distributed_clocks: bool,
    /// RxPDOs assigned (0x1C12) with their entries.
    pub rx_pdos: Vec<PdoReport>,
    /// TxPDOs assigned (0x1C13) with their entries.
    pub tx_pdos: Vec<PdoReport>,
}

/// One assigned PDO.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PdoReport {
    /// The mapping object (0x16xx, 0x1Axx).
    pub index: u16,
    /// What it maps, in order.
    pub entries: Vec<PdoEntry>,
}

/// One mapped object.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PdoEntry {
    /// Object index.
    pub index: u16,
    /// Sub-index.
    pub sub_index: u8,
    /// Length [bits].
    pub bits: u8,
}

async fn assignment<S: std::ops::Deref<Target = ethercrab::SubDevice>>(
    sd: &ethercrab::SubDeviceRef<'_, S>,
    assign: u16,
) -> Vec<PdoReport> {
    let mut pdos = Vec::new();
    let Ok(n) = sd.sdo_read::<u8>(assign, 0).await else {
        return pdos;
    };
    for slot in 1..=n {
        let Ok(pdo) = sd.sdo_read::<u16>(assign, slot).await else {
            continue;
        };
        let mut entries = Vec::new();
        if let Ok(m) = sd.sdo_read::<u8>(pdo, 0).await {
            for sub in 1..=m {
                if let Ok(e) = sd.sdo_read::<u32>(pdo, sub).await {
                    entries.push(PdoEntry {
                        index: (e >> 16) as u16,
                        sub_index: (e >> 8) as u8,
                        bits: e as u8,
                    });
                }
            }
        }
        pdos.push(PdoReport {
            index: pdo,
            entries,
        });
    }
    pdos
}

/// Discover the slaves on `config.interface` and read what `trident drive scan` shows; the bus
/// is left in INIT.
pub fn scan(config: &DriveConfig) -> Result<Vec<SlaveReport>, BusError> {
    let (mut bus, md, interface) = Bus::open(config, Use::Scan, None)?;
    let reports = futures_lite::future::block_on(async {
        let group = discover(&md, &interface).await?;
        let mut reports = Vec::new();
        for (position, sd) in group.iter(&md).enumerate() {
            let identity = read_identity(&sd, position).await.ok();
            let state = sd
                .status()
                .await
                .map(|(s, _)| s)
                .unwrap_or(SubDeviceState::None);
            let supported_modes = optional_u32(&sd, 0x6502, 0).await;
            reports.push(SlaveReport {
                position,
                address: sd.configured_address(),
                name: sd.name().to_string(),
                identity: identity.map(|(i, _)| i),
                device_type: identity.map(|(_, t)| t),
                supported_modes,
                cst: supported_modes.is_some_and(|m| m & (1 << 9) != 0),
                state: state.to_string(),
                distributed_clocks: sd.dc_support().any(),
                rx_pdos: assignment(&sd, pdo::RX_ASSIGN).await,
                tx_pdos: assignment(&sd, pdo::TX_ASSIGN).await,
            });
        }
        if let Err(e) = group.into_init(&md).await {
            tracing::warn!(error = %e, "scan: the bus did not go back to INIT");
        }
        Ok::<_, BusError>(reports)
    });
    drop(md);
    bus.close();
    reports
}
