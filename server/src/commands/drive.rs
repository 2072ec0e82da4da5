//! `trident drive scan`, and the flags that choose the drive the loop runs (`--drive
//! sim|ethercat`), shared by `serve` and `rt-check` (the drive itself is opened by the
//! station: [`crate::station::drive`]).

use std::path::PathBuf;

use trident_ethercat::{DriveConfig, DriveKind, SlaveReport};

use super::CliError;

/// The flags that choose the drive.
#[derive(Debug, Default, Clone, clap::Args)]
pub struct DriveFlags {
    /// Which drive the loop runs: sim (the simulated robot) or ethercat.
    #[arg(long, value_name = "KIND")]
    pub drive: Option<DriveKindArg>,
    /// The EtherCAT interface (implies --drive ethercat unless --drive is given).
    #[arg(long, value_name = "IFACE")]
    pub interface: Option<String>,
    /// The simulated drive's watchdog in loop periods: torque off and a drive fault (0x8130)
    /// when no torque command came for this long (a host stall); 0 = off, 3 = strict like a
    /// real drive's [default: 125 (250 ms at 2 ms), `[drive] sim_watchdog_periods`].
    #[arg(long, value_name = "PERIODS")]
    pub sim_watchdog_periods: Option<u32>,
}

/// `--drive`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DriveKindArg {
    /// The simulated robot.
    Sim,
    /// CiA 402 drives on EtherCAT.
    Ethercat,
}

impl DriveFlags {
    /// Apply the flags over the `[drive]` table.
    pub fn apply(&self, config: &mut DriveConfig) {
        if let Some(i) = &self.interface {
            config.interface = Some(i.clone());
            config.kind = DriveKind::Ethercat;
        }
        if let Some(n) = self.sim_watchdog_periods {
            config.sim_watchdog_periods = n;
        }
        match self.drive {
            Some(DriveKindArg::Sim) => config.kind = DriveKind::Sim,
            Some(DriveKindArg::Ethercat) => config.kind = DriveKind::Ethercat,
            None => {}
        }
    }
}

/// `trident drive`.
#[derive(Debug, clap::Args)]
pub struct DriveArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: DriveCommand,
}

/// `trident drive …`.
#[derive(Debug, clap::Subcommand)]
pub enum DriveCommand {
    /// List the EtherCAT slaves on an interface: identity, state, modes, PDO assignment.
    Scan(ScanArgs),
}

/// `trident drive scan`.
#[derive(Debug, clap::Args)]
pub struct ScanArgs {
    /// The interface.
    #[arg(long, value_name = "IFACE")]
    pub interface: String,
    /// A configuration file whose `[drive]` table gives the timeouts.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// One JSON array instead of a table.
    #[arg(long)]
    pub json: bool,
}

fn modes_text(modes: u32) -> String {
    const NAMES: [(u32, &str); 10] = [
        (0, "pp"),
        (1, "vl"),
        (2, "pv"),
        (3, "tq"),
        (5, "hm"),
        (6, "ip"),
        (7, "csp"),
        (8, "csv"),
        (9, "cst"),
        (10, "cstca"),
    ];
    NAMES
        .iter()
        .filter(|(bit, _)| modes & (1 << bit) != 0)
        .map(|(_, n)| *n)
        .collect::<Vec<_>>()
        .join(",")
}

fn pdos_text(pdos: &[trident_ethercat::scan::PdoReport]) -> String {
    pdos.iter()
        .map(|pdo| {
            let e: Vec<String> = pdo
                .entries
                .iter()
                .map(|e| format!("{:#06x}:{}/{}", e.index, e.sub_index, e.bits))
                .collect();
            format!("{:#06x}[{}]", pdo.index, e.join(" "))
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// Print a scan as a table.
pub fn print_table(slaves: &[SlaveReport]) {
    println!("{} slaves", slaves.len());
    for s in slaves {
        println!(
            "{:>2}  {:#06x}  {:<28} {:<8} dc:{:<3} modes:{}",
            s.position,
            s.address,
            s.name,
            s.state,
            if s.distributed_clocks { "yes" } else { "no" },
            s.supported_modes
                .map(modes_text)
                .unwrap_or_else(|| "?".into()),
        );
        if let Some(id) = &s.identity {
            println!("    identity: {id}");
        }
        println!("    RxPDO: {}", pdos_text(&s.rx_pdos));
        println!("    TxPDO: {}", pdos_text(&s.tx_pdos));
        if !s.cst {
            println!("    (no cyclic synchronous torque: Trident cannot drive it)");
        }
    }
}

/// Run the command.
pub fn run(args: &DriveArgs) -> Result<(), CliError> {
    crate::logging::init(crate::logging::LogFormat::Human);
    match &args.command {
        DriveCommand::Scan(scan) => {
            let mut config = match &scan.config {
                Some(path) => {
                    crate::config::ServerConfig::from_file(path)
                        .map_err(CliError::bad)?
                        .drive
                }
                None => DriveConfig::default(),
            };
            config.interface = Some(scan.interface.clone());
            let slaves = trident_ethercat::scan(&config).map_err(|e| match e {
                trident_ethercat::BusError::Interface { .. } => CliError::bad(e),
                e => CliError::Failure(anyhow::anyhow!("{e}")),
            })?;
            if scan.json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&slaves).map_err(anyhow::Error::from)?
                );
            } else {
                print_table(&slaves);
            }
            Ok(())
        }
    }
}
