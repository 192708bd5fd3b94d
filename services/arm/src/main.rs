//! `arm --station <file> --service <name>`: the 1 kHz Cartesian impedance controller on the
//! backend of its `[service.arm]` table (`sim`, or `franka` at `robot_ip`).

use anyhow::bail;
use arm::backend::{Backend, FrankaBackend, FrankaSettings, SimArm};
use arm::{ArmController, ArmLoop};
use arm_control::{PandaDynamics, PipelineConfig};
use station_config::{ArmBackendKind, ArmSpec};
use station_msgs::ArmHardwareState;
use station_service::hardware::HardwareConfig;
use std::process::ExitCode;

fn main() -> ExitCode {
    station_service::exit_code("arm", run())
}

fn run() -> anyhow::Result<()> {
    let mut ctx = station_service::start()?;
    // Every arm service has its table (defaults filled in by the station file).
    let spec = ctx.spec.arm.clone().unwrap_or_default();
    match (spec.backend, spec.robot_ip) {
        (ArmBackendKind::Sim, _) => {
            let backend = SimArm::open_arm(&ctx.ipc)?;
            control(&mut ctx, backend, &spec)
        }
        (ArmBackendKind::Franka, Some(ip)) => {
            let backend = FrankaBackend::connect(&ctx.ipc, ip, FrankaSettings::from_spec(&spec))?;
            control(&mut ctx, backend, &spec)
        }
        (ArmBackendKind::Franka, None) => bail!(
            "{}: service {}: backend \"franka\" needs robot_ip",
            ctx.station.path.display(),
            ctx.spec.name
        ),
    }
}

/// The controller's settings from `[service.arm]`: the default gains of targets that ask for
/// none, the limits (the station file checked they only tighten the controller's own), and the
/// payload of the Coriolis model.
fn pipeline_config(spec: &ArmSpec) -> PipelineConfig {
    let d = PipelineConfig::default();
    PipelineConfig {
        gains: spec.gains,
        impedance: spec.limits.apply(d.impedance),
        coriolis: Some(PandaDynamics::with_payload(&spec.load)),
        ..d
    }
}

fn control<B: Backend<State = ArmHardwareState, Command = [f64; 7]>>(
    ctx: &mut station_service::ServiceContext,
    backend: B,
    spec: &ArmSpec,
) -> anyhow::Result<()> {
    let hardware = HardwareConfig {
        state_timeout: spec.state_timeout,
        first_state_timeout: spec.first_state_timeout,
        ..arm::HARDWARE
    };
    let controller = ArmController::configure(&ctx.ipc, pipeline_config(spec))?;
    let mut arm = ArmLoop::configure(&ctx.ipc, backend, controller, hardware)?;
    // Activate (the first state), then the 1 kHz loop: paced by the hardware's states, no
    // allocation, no other wait.
    station_service::lifecycle::run(&mut ctx.health, &mut arm)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use station_config::ArmLimits;

    #[test]
    fn the_table_sets_gains_and_tightens_limits() {
        let d = pipeline_config(&ArmSpec::default());
        assert_eq!(
            d,
            PipelineConfig {
                coriolis: Some(PandaDynamics::with_payload(&station_config::HAND_PAYLOAD)),
                ..PipelineConfig::default()
            }
        );
        let mut spec = ArmSpec::default();
        spec.gains.translational_stiffness = 800.0;
        spec.limits = ArmLimits {
            max_torque_step_nm: 0.5,
            ..ArmLimits::controller()
        };
        let c = pipeline_config(&spec);
        assert_eq!(c.gains.translational_stiffness, 800.0);
        assert_eq!(c.impedance.max_torque_step_nm, 0.5);
        assert_eq!(
            c.impedance.position_error_clip_m,
            PipelineConfig::default().impedance.position_error_clip_m
        );
    }
}
