//! `teleop certify`: the chapter-5 predictor's stability certificate for the
//! scenario's gains and nominal delays (SPEC 5.1).

use super::parse_overrides;
use crate::cli::CertifyArgs;
use anyhow::Result;
use std::process::ExitCode;
use teleop_ground::station::StationCore;
use teleop_protocol::Time;
use teleop_scenarios::Scenario;
use teleop_vehicle::VehicleCore;

pub fn certify(args: CertifyArgs) -> Result<ExitCode> {
    let overrides = parse_overrides(&args.overrides.set)?;
    let scenario = Scenario::load(&args.scenario, &overrides)?;
    // The certificate the station itself computes when the vehicle attaches.
    let mut ground = scenario.ground.clone();
    ground.require_certified_gains = false;
    let mut station = StationCore::new(&ground, Time::ZERO)?;
    let info = VehicleCore::new_simulated(1, &scenario.vehicle, 0)?.info();
    station.attach(Time::ZERO, &info);
    match station.certificate(info.id) {
        Some(certificate) => {
            print!("{certificate}");
            Ok(if certificate.ok() { ExitCode::SUCCESS } else { ExitCode::from(2) })
        }
        None => {
            println!(
                "predictor `{}` has no delay certificate (only the chapter-5 predictor has one)",
                scenario.ground.predictor.kind()
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}
