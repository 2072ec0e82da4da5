//! `trident-ecat-sim`: a simulated segment of three CiA 402 drives on an interface, for trying
//! Trident's EtherCAT master by hand (`trident drive scan --interface IFACE`).

use clap::Parser;
use trident_ecat_sim::{RunningSegment, SegmentConfig};

/// A simulated EtherCAT segment of three CiA 402 servo drives with the robot's plant behind them.
#[derive(Parser)]
struct Args {
    /// The interface to answer on (e.g. one end of a veth pair).
    #[arg(long)]
    interface: String,
    /// Enter this network namespace first (a path such as /run/netns/NAME).
    #[arg(long)]
    netns: Option<std::path::PathBuf>,
    /// Plant preset or file.
    #[arg(long, default_value = "paper")]
    plant: String,
    /// The master's cycle [s].
    #[arg(long, default_value_t = 0.002)]
    period_s: f64,
    /// Bus order of the joints, e.g. "2,0,1" (the drive at bus position 0 turns joint 2).
    #[arg(long, default_value = "0,1,2")]
    joints: String,
    /// Drives without distributed clocks.
    #[arg(long)]
    no_dc: bool,
    /// Print the counters every this many seconds (0: never).
    #[arg(long, default_value_t = 5.0)]
    report_s: f64,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let mut config = SegmentConfig::robot(&args.plant)?;
    config.period_s = args.period_s;
    let joints: Vec<usize> = args
        .joints
        .split(',')
        .map(|j| j.trim().parse())
        .collect::<Result<_, _>>()?;
    anyhow::ensure!(joints.len() == 3, "--joints needs three joint numbers");
    for (servo, joint) in config.servos.iter_mut().zip(joints) {
        *servo = trident_ecat_sim::ServoConfig::robot_axis(joint);
        servo.distributed_clocks = !args.no_dc;
    }
    let segment = RunningSegment::spawn(&args.interface, args.netns.clone(), &config)?;
    eprintln!(
        "trident-ecat-sim: three drives answering on {}",
        args.interface
    );
    loop {
        std::thread::sleep(std::time::Duration::from_secs_f64(args.report_s.max(0.5)));
        if args.report_s > 0.0 {
            use std::sync::atomic::Ordering::Relaxed;
            let s = &segment.stats;
            eprintln!(
                "frames {} (process data {}), dropped {}, ignored {}",
                s.frames.load(Relaxed),
                s.process_data_frames.load(Relaxed),
                s.dropped.load(Relaxed),
                s.ignored.load(Relaxed)
            );
        }
    }
}
