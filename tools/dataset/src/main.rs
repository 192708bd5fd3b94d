//! `dataset`: the recorded episodes of a station (its recorder's folder) as a dataset.

use anyhow::{Context, bail};
use clap::{Parser, Subcommand, ValueEnum};
use dataset::{
    EPISODES_PER_CONFIG, advise, curate, filtered_because, list, resets, split, stats, stats_table,
    task_config,
};
use episode_store::{Label, Store};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "dataset",
    about = "The recorded episodes: list, show, label, curate, stats, advise, resets, split, export, import, check"
)]
struct Cli {
    /// The episode folder (default: the `dir` of the station's recorder).
    #[arg(long, global = true)]
    dir: Option<PathBuf>,
    /// The station file whose recorder's folder to use.
    #[arg(long, default_value = "configs/station.toml", global = true)]
    station: PathBuf,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// One line per episode.
    List,
    /// One episode's metadata, whole.
    Show { episode: u32 },
    /// Label an episode.
    Label {
        episode: u32,
        #[arg(value_enum)]
        label: LabelArg,
        #[arg(long, default_value = "")]
        note: String,
    },
    /// A curator (not the episode's operator) keeps or removes an episode.
    Curate {
        episode: u32,
        #[arg(value_enum)]
        decision: Decision,
        #[arg(long)]
        curator: String,
        #[arg(long, default_value = "")]
        reason: String,
    },
    /// The paper's table per task: # success, # filtered, # task configs.
    Stats {
        /// JSON instead of the Markdown table.
        #[arg(long)]
        json: bool,
    },
    /// Whether to change the task config: episodes collected on the newest episode's config.
    Advise {
        task: String,
        #[arg(long, default_value_t = EPISODES_PER_CONFIG)]
        per_config: usize,
    },
    /// The scenes to reset to for self-correction data: rollouts labelled failure.
    Resets,
    /// Training data (complete, kept, successful) into train and validation.
    Split {
        #[arg(long)]
        task: Option<String>,
        #[arg(long, default_value_t = 0.1)]
        validation: f64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Write the split here as JSON (default: print it).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Episodes to a new LeRobot v3.0 dataset folder (parquet, MP4, stats), resampled to --fps.
    Export {
        /// The dataset folder to make (must not exist, or be empty).
        out: PathBuf,
        /// These episodes (any that finished or were interrupted); default: the training data
        /// (complete, kept, labelled a success).
        #[arg(long = "episode", value_delimiter = ',')]
        episodes: Vec<u32>,
        /// Only the training data of this task.
        #[arg(long)]
        task: Option<String>,
        #[arg(long, default_value_t = 15)]
        fps: u32,
        #[arg(long, value_enum, default_value_t = CodecArg::H264)]
        codec: CodecArg,
    },
    /// A LeRobot v3.0 dataset of this station's layout into the episode folder, one episode
    /// each (then label, curate, export them as any other).
    Import {
        root: PathBuf,
        /// The label the imported episodes get.
        #[arg(long, value_enum, default_value_t = LabelArg::Unlabelled)]
        label: LabelArg,
    },
    /// Checks a LeRobot v3.0 dataset folder as lerobot would read it: tables, indexes,
    /// timestamps, video frames; prints what it holds.
    Check {
        root: PathBuf,
        /// Skip decoding the videos.
        #[arg(long)]
        no_video: bool,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum CodecArg {
    H264,
    Av1,
}

#[derive(Clone, Copy, ValueEnum)]
enum LabelArg {
    Success,
    Failure,
    Unlabelled,
}

impl From<LabelArg> for Label {
    fn from(l: LabelArg) -> Self {
        match l {
            LabelArg::Success => Label::Success,
            LabelArg::Failure => Label::Failure,
            LabelArg::Unlabelled => Label::Unlabelled,
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum Decision {
    Keep,
    Remove,
}

fn main() -> ExitCode {
    station_service::exit_code("dataset", run())
}

fn folder(cli: &Cli) -> anyhow::Result<PathBuf> {
    if let Some(d) = &cli.dir {
        return Ok(d.clone());
    }
    let station = station_service::load_station(&cli.station, None)?;
    station
        .services
        .iter()
        .find_map(|s| s.recorder.as_ref().map(|r| r.dir.clone()))
        .with_context(|| {
            format!(
                "{}: no recorder service; pass --dir",
                station.path.display()
            )
        })
}

fn run() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if let Command::Check { root, no_video } = &cli.command {
        return check(root, !*no_video);
    }
    let dir = folder(&cli)?;
    // An import may start a new episode folder; everything else reads an existing one.
    if matches!(cli.command, Command::Import { .. }) {
        std::fs::create_dir_all(&dir).with_context(|| dir.display().to_string())?;
    }
    if !dir.is_dir() {
        bail!("{}: no such episode folder", dir.display());
    }
    let store = Store::open(&dir)?;
    match &cli.command {
        Command::List => print!("{}", list(&store.list()?)),
        Command::Show { episode } => {
            let m = store.load(*episode)?;
            println!("{}", serde_json::to_string_pretty(&m)?);
            println!("task config: {}", task_config(&m));
            match filtered_because(&m) {
                Some(why) => println!("not training data: {why}"),
                None if m.label != Label::Success => {
                    println!("not training data: not labelled a success")
                }
                None => println!("training data"),
            }
        }
        Command::Label {
            episode,
            label,
            note,
        } => {
            let mut m = store.load(*episode)?;
            m.label = Label::from(*label);
            m.label_note = note.clone();
            store.save(&m)?;
            println!("episode {episode}: {:?}", m.label);
        }
        Command::Curate {
            episode,
            decision,
            curator,
            reason,
        } => {
            let mut m = store.load(*episode)?;
            let kept = matches!(decision, Decision::Keep);
            curate(&mut m, kept, curator, reason).map_err(anyhow::Error::msg)?;
            store.save(&m)?;
            println!(
                "episode {episode}: {} by {curator}",
                if kept { "kept" } else { "removed" }
            );
        }
        Command::Stats { json } => {
            let s = stats(&store.list()?);
            if *json {
                println!("{}", serde_json::to_string_pretty(&s)?);
            } else {
                print!("{}", stats_table(&s));
            }
        }
        Command::Advise { task, per_config } => {
            println!("{}", advise(&store.list()?, task, *per_config))
        }
        Command::Resets => {
            let all = store.list()?;
            let r = resets(&all);
            if r.is_empty() {
                println!("no evaluation failures");
            }
            for m in r {
                println!(
                    "episode {}: task {} config \"{}\"{}",
                    m.index,
                    m.task,
                    task_config(m),
                    if m.label_note.is_empty() {
                        String::new()
                    } else {
                        format!(" ({})", m.label_note)
                    }
                );
            }
        }
        Command::Split {
            task,
            validation,
            seed,
            out,
        } => {
            if !(0.0..1.0).contains(validation) {
                bail!("--validation {validation}: a fraction in [0, 1)");
            }
            let s = split(&store.list()?, task.as_deref(), *validation, *seed);
            let text = serde_json::to_string_pretty(&s)? + "\n";
            match out {
                Some(p) => {
                    std::fs::write(p, &text).with_context(|| p.display().to_string())?;
                    println!(
                        "{}: {} train, {} validation",
                        p.display(),
                        s.train.len(),
                        s.validation.len()
                    );
                }
                None => print!("{text}"),
            }
        }
        Command::Export {
            out,
            episodes,
            task,
            fps,
            codec,
        } => {
            let chosen = if episodes.is_empty() {
                let all = store.list()?;
                all.into_iter()
                    .filter(|m| dataset::is_training_data(m))
                    .filter(|m| task.as_ref().is_none_or(|t| &m.task == t))
                    .collect::<Vec<_>>()
            } else {
                let mut v = Vec::new();
                for &i in episodes {
                    let m = store.load(i)?;
                    if m.status == episode_store::FileStatus::Recording {
                        bail!("episode {i}: still recording");
                    }
                    v.push(m);
                }
                v
            };
            if chosen.is_empty() {
                bail!(
                    "{}: no training data to export{} (label episodes a success, or name them with --episode)",
                    dir.display(),
                    task.as_ref()
                        .map_or(String::new(), |t| format!(" for task {t}"))
                );
            }
            let codec = match codec {
                CodecArg::H264 => lerobot_dataset::VideoCodec::H264,
                CodecArg::Av1 => lerobot_dataset::VideoCodec::Av1,
            };
            let bar = indicatif::ProgressBar::new(0);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "episode {msg} [{bar:40}] {pos}/{len} frames, {per_sec}, eta {eta}",
                )
                .expect("a fixed template")
                .progress_chars("=> "),
            );
            let n = chosen.len();
            let started = std::time::Instant::now();
            let reports =
                dataset::export::export(&store, &chosen, out, *fps, codec, |ep, done, total| {
                    bar.set_length(total);
                    bar.set_position(done);
                    bar.set_message(format!("{}/{n}", ep + 1));
                })?;
            bar.finish_and_clear();
            let frames: u64 = reports.iter().map(|r| r.frames).sum();
            for r in &reports {
                let cams: Vec<String> = r
                    .cameras
                    .iter()
                    .map(|c| {
                        format!(
                            "{} ±{:.1} ms {}r {}s",
                            c.camera, c.max_offset_ms, c.repeated, c.skipped
                        )
                    })
                    .collect();
                println!(
                    "episode {} -> {}: {} frames ({:.1} s), state ±{:.2} ms, cameras: {}{}",
                    r.source_episode,
                    r.episode_index,
                    r.frames,
                    r.frames as f64 / r.fps as f64,
                    r.max_state_offset_ms,
                    cams.join(", "),
                    r.cut_short
                        .as_ref()
                        .map_or(String::new(), |c| format!(" (cut short: {c})"))
                );
            }
            println!(
                "{}: {} episodes, {frames} frames at {fps} fps in {:.1} s",
                out.display(),
                reports.len(),
                started.elapsed().as_secs_f64()
            );
        }
        Command::Import { root, label } => {
            let label = Label::from(*label);
            let bar = indicatif::ProgressBar::new(0);
            let made =
                dataset::import::import(root, &store, "lerobot-import", label, |n, total| {
                    bar.set_length(total as u64);
                    bar.set_position(n as u64);
                })?;
            bar.finish_and_clear();
            for (from, to) in &made {
                println!("LeRobot episode {from} -> episode {to}");
            }
            println!(
                "{}: {} episodes imported into {}",
                root.display(),
                made.len(),
                dir.display()
            );
        }
        Command::Check { .. } => unreachable!("handled before the store is opened"),
    }
    Ok(())
}

fn check(root: &std::path::Path, video: bool) -> anyhow::Result<()> {
    let ds = lerobot_dataset::Dataset::open(root)?;
    let frames = ds.frames()?;
    println!(
        "{}: LeRobot {} at {} fps, {} episodes, {} frames, tasks {:?}",
        root.display(),
        ds.info.codebase_version,
        ds.info.fps,
        ds.episodes.len(),
        frames.len,
        ds.tasks
    );
    for (k, f) in &ds.info.features {
        println!("  {k}: {} {:?}", f.dtype, f.shape);
    }
    if video {
        for key in ds.info.video_keys() {
            for e in 0..ds.episodes.len() {
                ds.video_frames(e, &key)?;
            }
            println!("  {key}: every frame of every episode decoded at k / fps");
        }
    }
    println!("ok");
    Ok(())
}
