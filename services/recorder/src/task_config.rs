//! The task config of a sim episode, for its metadata: drawn exactly as the sim draws it (the
//! same scene and seed give the same table, background, lighting and distractors).

use episode_store::TaskConfigRecord;
use sim_scene::task::{TaskConfig, Workspace};
use sim_scene::{Scene, model};

/// Draws the config of `scene` at `seed` (one compile of the scene's plain model, for the room
/// its distractors may take).
pub fn of_sim(scene: Scene, seed: u64) -> Result<TaskConfigRecord, sim_scene::SceneError> {
    let plain = model::load(scene)?;
    let task = TaskConfig::draw(seed, &Workspace::of(scene, &plain)?);
    Ok(record(&task))
}

pub fn record(task: &TaskConfig) -> TaskConfigRecord {
    let l = &task.light;
    TaskConfigRecord {
        table: task.table.to_string(),
        background: task.floor.to_string(),
        lighting: format!(
            "tilt {:.0} deg azimuth {:.0} deg intensity {:.2} warmth {:+.2} ambient {:.2}",
            l.tilt_rad.to_degrees(),
            l.azimuth_rad.to_degrees(),
            l.intensity,
            l.warmth,
            l.ambient
        ),
        distractors: task
            .distractors
            .iter()
            .map(|d| {
                let [r, g, b] = d.rgb;
                format!("{} ({r:.2} {g:.2} {b:.2}) at ({:.2}, {:.2})", d.shape, d.xy[0], d.xy[1])
            })
            .collect(),
    }
}
