//! `sim --station <file> --service <name>`: the simulated robot world of the station's scene,
//! set by its `[service.sim]` table (see the crate docs of `sim`).

use sim::{SimArgs, World};
use std::process::ExitCode;

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("sim: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> anyhow::Result<()> {
    let mut ctx = station_service::start()?;
    let args = SimArgs::from_station(&ctx.station, &ctx.spec)?;
    let mut world = World::new(args.world_config())?;
    // Once, so that a recording's log says what its episode looked like.
    eprintln!(
        "sim: scene {} seed {}: {}",
        args.scene.name(),
        args.table.seed,
        world.task_config()
    );
    if args.table.stage != station_msgs::StagedFailure::None {
        let s = world.stage(args.table.stage)?;
        let ((p0, y0), (p1, y1)) = (s.loaf_before, s.loaf);
        eprintln!(
            "sim: staged {}: the loaf moved from ({:.3}, {:.3}) yaw {:.2} to ({:.3}, {:.3}) yaw \
             {:.2}; the flange at ({:.3}, {:.3}, {:.3})",
            s.failure.label(),
            p0[0],
            p0[1],
            y0,
            p1[0],
            p1[1],
            y1,
            s.flange.translation.x,
            s.flange.translation.y,
            s.flange.translation.z
        );
    }
    sim::run_loop(&ctx.ipc, &mut ctx.health, &mut world, &args)?;
    Ok(())
}
