//! Opening a LeRobot v3.0 dataset (ours or anyone's), with the checks lerobot's own reader
//! does not make and silently suffers from.

use crate::info::{self, Info};
use crate::{LeRobotError, Result, table, video};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Where one episode's frames of one camera are.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoRef {
    pub chunk_index: u64,
    pub file_index: u64,
    pub from_timestamp: f64,
    pub to_timestamp: f64,
}

/// One row of `meta/episodes`.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeEntry {
    pub episode_index: u64,
    pub tasks: Vec<String>,
    pub length: u64,
    pub data_chunk_index: u64,
    pub data_file_index: u64,
    pub dataset_from_index: u64,
    pub dataset_to_index: u64,
    pub videos: BTreeMap<String, VideoRef>,
}

/// Every frame row of the dataset, column by column.
#[derive(Debug, Clone, Default)]
pub struct Frames {
    pub len: usize,
    /// Float features (vectors and scalars), as float32 as lerobot hands them out: width and
    /// row-major values.
    pub vectors: BTreeMap<String, (usize, Vec<f32>)>,
    pub timestamp: Vec<f32>,
    pub frame_index: Vec<i64>,
    pub episode_index: Vec<i64>,
    pub index: Vec<i64>,
    pub task_index: Vec<i64>,
}

impl Frames {
    /// Row `i` of a vector feature.
    pub fn row(&self, feature: &str, i: usize) -> Option<&[f32]> {
        let (w, v) = self.vectors.get(feature)?;
        v.get(i * w..(i + 1) * w)
    }
}

#[derive(Debug, Clone)]
pub struct Dataset {
    pub root: PathBuf,
    pub info: Info,
    /// Task strings by task_index.
    pub tasks: Vec<String>,
    /// By episode_index.
    pub episodes: Vec<EpisodeEntry>,
}

fn invalid(path: &Path, message: impl Into<String>) -> LeRobotError {
    LeRobotError::Invalid {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Half a millisecond: lerobot's own tolerance is 0.1 ms; float32 timestamps of an hour-long
/// episode are good to about 0.2 ms.
const TIMESTAMP_TOLERANCE_S: f64 = 5e-4;

impl Dataset {
    pub fn open(root: &Path) -> Result<Self> {
        let info = Info::load(root)?;
        let tasks = read_tasks(root)?;
        let episodes = read_episodes(root, &info)?;
        let path = root.join(info::EPISODES_PATH);
        let total: u64 = episodes.iter().map(|e| e.length).sum();
        if total != info.total_frames {
            return Err(invalid(
                &root.join(info::INFO_PATH),
                format!("total_frames {} but the episodes hold {total} frames", info.total_frames),
            ));
        }
        if episodes.len() as u64 != info.total_episodes {
            return Err(invalid(
                &root.join(info::INFO_PATH),
                format!("total_episodes {} but {} episode rows", info.total_episodes, episodes.len()),
            ));
        }
        for e in &episodes {
            if let Some(t) = e.tasks.iter().find(|t| !tasks.contains(t)) {
                return Err(invalid(&path, format!("episode {}: task {t:?} is not in meta/tasks.parquet", e.episode_index)));
            }
            for key in info.video_keys() {
                if !e.videos.contains_key(&key) {
                    return Err(invalid(&path, format!("episode {}: no videos/{key}/* columns", e.episode_index)));
                }
            }
        }
        Ok(Self {
            root: root.to_path_buf(),
            info,
            tasks,
            episodes,
        })
    }

    /// Every data row, checked: `index` is the row position, each episode's rows are where its
    /// entry says with frame_index 0.. and timestamp frame_index / fps, every task_index names a
    /// task, every vector feature has its declared width.
    pub fn frames(&self) -> Result<Frames> {
        let mut files: Vec<(u64, u64)> = self
            .episodes
            .iter()
            .map(|e| (e.data_chunk_index, e.data_file_index))
            .collect();
        files.dedup();
        let vector_keys: Vec<(String, usize)> = self
            .info
            .features
            .iter()
            .filter(|(k, f)| {
                !f.is_video()
                    && f.dtype != "image"
                    && f.dtype.starts_with("float")
                    && !info::DEFAULT_FEATURES.iter().any(|(d, _)| d == k)
            })
            .map(|(k, f)| (k.clone(), f.width()))
            .collect();
        let mut out = Frames::default();
        for (chunk, file) in files {
            let path = self.info.data_file(&self.root, chunk, file);
            let t = table::read(&path)?;
            for (key, width) in &vector_keys {
                let (w, v) = t.vectors_f32(&path, key)?;
                if w != *width && t.rows > 0 {
                    return Err(LeRobotError::Feature {
                        path: path.clone(),
                        feature: key.clone(),
                        message: format!("{w} numbers a row, info.json declares {width}"),
                    });
                }
                let e = out.vectors.entry(key.clone()).or_insert((*width, Vec::new()));
                e.1.extend(v);
            }
            out.timestamp.extend(t.f64s(&path, "timestamp")?.into_iter().map(|x| x as f32));
            out.frame_index.extend(t.i64s(&path, "frame_index")?);
            out.episode_index.extend(t.i64s(&path, "episode_index")?);
            out.index.extend(t.i64s(&path, "index")?);
            out.task_index.extend(t.i64s(&path, "task_index")?);
            // The rows of a file must be where its episodes say.
            let start = out.len;
            out.len += t.rows;
            for (i, &idx) in out.index[start..].iter().enumerate() {
                if idx != (start + i) as i64 {
                    return Err(invalid(
                        &path,
                        format!(
                            "row {i}: index {idx}, expected {} (lerobot reads a frame by its index as the row position)",
                            start + i
                        ),
                    ));
                }
            }
        }
        let path = self.root.join("data");
        if out.len as u64 != self.info.total_frames {
            return Err(invalid(&path, format!("{} rows, info.json says total_frames {}", out.len, self.info.total_frames)));
        }
        let fps = self.info.fps as f64;
        for e in &self.episodes {
            for (k, r) in (e.dataset_from_index..e.dataset_to_index).enumerate() {
                let r = r as usize;
                if out.episode_index[r] != e.episode_index as i64 || out.frame_index[r] != k as i64 {
                    return Err(invalid(
                        &path,
                        format!(
                            "row {r}: episode {} frame {}, the episodes table puts episode {} frame {k} there",
                            out.episode_index[r], out.frame_index[r], e.episode_index
                        ),
                    ));
                }
                let ts = out.timestamp[r] as f64;
                if (ts - k as f64 / fps).abs() > TIMESTAMP_TOLERANCE_S {
                    return Err(invalid(
                        &path,
                        format!("row {r}: timestamp {ts} s, frame {k} at {fps} fps is at {} s", k as f64 / fps),
                    ));
                }
                if out.task_index[r] < 0 || out.task_index[r] as usize >= self.tasks.len() {
                    return Err(invalid(&path, format!("row {r}: task_index {} names no task", out.task_index[r])));
                }
            }
        }
        Ok(out)
    }

    /// The frames of one episode's camera stream as RGB8, checked: as many as the episode's
    /// length, frame k at k / fps from the episode's start in its file.
    pub fn video_frames(&self, episode: usize, key: &str) -> Result<Vec<Vec<u8>>> {
        let ep = self
            .episodes
            .get(episode)
            .ok_or_else(|| LeRobotError::Usage(format!("no episode {episode}")))?;
        let feature = self.info.features.get(key).filter(|f| f.is_video()).ok_or_else(|| {
            LeRobotError::Usage(format!("{}: no video feature `{key}`", self.root.display()))
        })?;
        let (h, w) = match feature.shape.as_slice() {
            [h, w, 3] => (*h as u32, *w as u32),
            s => {
                return Err(LeRobotError::Feature {
                    path: self.root.join(info::INFO_PATH),
                    feature: key.into(),
                    message: format!("shape {s:?}, expected [height, width, 3]"),
                });
            }
        };
        let v = &ep.videos[key];
        let path = self
            .info
            .video_file(&self.root, key, v.chunk_index, v.file_index)
            .ok_or_else(|| invalid(&self.root.join(info::INFO_PATH), "no video_path"))?;
        let frames = video::decode_rgb(&path, w, h)?;
        let times = video::frame_times(&path)?;
        if times.len() != frames.len() {
            return Err(invalid(&path, format!("{} frames decoded, {} frame times", frames.len(), times.len())));
        }
        let fps = self.info.fps as f64;
        let tol = 1e-4;
        let picked: Vec<(f64, Vec<u8>)> = times
            .into_iter()
            .zip(frames)
            .filter(|(t, _)| *t >= v.from_timestamp - tol && *t < v.to_timestamp - tol)
            .collect();
        if picked.len() as u64 != ep.length {
            return Err(invalid(
                &path,
                format!("episode {}: {} frames in [{}, {}) s, its length is {}", ep.episode_index, picked.len(), v.from_timestamp, v.to_timestamp, ep.length),
            ));
        }
        for (k, (t, _)) in picked.iter().enumerate() {
            let want = v.from_timestamp + k as f64 / fps;
            if (t - want).abs() > tol {
                return Err(invalid(&path, format!("frame {k} at {t} s, expected {want} s (k / fps)")));
            }
        }
        Ok(picked.into_iter().map(|(_, f)| f).collect())
    }
}

fn read_tasks(root: &Path) -> Result<Vec<String>> {
    let path = root.join(info::TASKS_PATH);
    let t = table::read(&path)?;
    // The task strings are the pandas index: named by the pandas metadata, `__index_level_0__`
    // when unnamed. A file without it has lost its tasks (they would read as row numbers).
    let index_col = t
        .metadata
        .get("pandas")
        .and_then(|p| serde_json::from_str::<serde_json::Value>(p).ok())
        .and_then(|p| p["index_columns"][0].as_str().map(str::to_string))
        .or_else(|| t.has("__index_level_0__").then(|| "__index_level_0__".into()))
        .or_else(|| t.has("task").then(|| "task".into()))
        .ok_or_else(|| {
            invalid(&path, "no task strings: the pandas index (the task) was not kept; lerobot would read every task as its row number")
        })?;
    let names = t.strings(&path, &index_col)?;
    let idx = t.i64s(&path, "task_index")?;
    let n = names.len();
    let mut tasks = vec![String::new(); n];
    for (name, i) in names.into_iter().zip(idx) {
        let slot = tasks
            .get_mut(i as usize)
            .filter(|_| i >= 0)
            .ok_or_else(|| invalid(&path, format!("task_index {i} out of 0..{n}")))?;
        *slot = name;
    }
    Ok(tasks)
}

fn read_episodes(root: &Path, info: &Info) -> Result<Vec<EpisodeEntry>> {
    let dir = root.join(info::EPISODES_PATH);
    let dir = dir.parent().and_then(Path::parent).unwrap_or(root).to_path_buf();
    let mut paths: Vec<PathBuf> = Vec::new();
    for chunk in std::fs::read_dir(&dir).map_err(crate::io_err(&dir))? {
        let chunk = chunk.map_err(crate::io_err(&dir))?.path();
        if chunk.is_dir() {
            for f in std::fs::read_dir(&chunk).map_err(crate::io_err(&chunk))? {
                let f = f.map_err(crate::io_err(&chunk))?.path();
                if f.extension().is_some_and(|x| x == "parquet") {
                    paths.push(f);
                }
            }
        }
    }
    paths.sort();
    let mut out = Vec::new();
    let keys = info.video_keys();
    for path in paths {
        let t = table::read(&path)?;
        let ep = t.i64s(&path, "episode_index")?;
        let tasks = t.string_lists(&path, "tasks")?;
        let length = t.i64s(&path, "length")?;
        let dc = t.i64s(&path, "data/chunk_index")?;
        let df = t.i64s(&path, "data/file_index")?;
        let from = t.i64s(&path, "dataset_from_index")?;
        let to = t.i64s(&path, "dataset_to_index")?;
        let mut videos: Vec<(String, Vec<i64>, Vec<i64>, Vec<f64>, Vec<f64>)> = Vec::new();
        for k in &keys {
            videos.push((
                k.clone(),
                t.i64s(&path, &format!("videos/{k}/chunk_index"))?,
                t.i64s(&path, &format!("videos/{k}/file_index"))?,
                t.f64s(&path, &format!("videos/{k}/from_timestamp"))?,
                t.f64s(&path, &format!("videos/{k}/to_timestamp"))?,
            ));
        }
        for i in 0..t.rows {
            if length[i] != to[i] - from[i] || length[i] < 0 {
                return Err(invalid(&path, format!("episode {}: length {} but rows {}..{}", ep[i], length[i], from[i], to[i])));
            }
            out.push(EpisodeEntry {
                episode_index: ep[i] as u64,
                tasks: tasks[i].clone(),
                length: length[i] as u64,
                data_chunk_index: dc[i] as u64,
                data_file_index: df[i] as u64,
                dataset_from_index: from[i] as u64,
                dataset_to_index: to[i] as u64,
                videos: videos
                    .iter()
                    .map(|(k, c, f, a, b)| {
                        (
                            k.clone(),
                            VideoRef {
                                chunk_index: c[i] as u64,
                                file_index: f[i] as u64,
                                from_timestamp: a[i],
                                to_timestamp: b[i],
                            },
                        )
                    })
                    .collect(),
            });
        }
    }
    out.sort_by_key(|e| e.episode_index);
    let mut next_row = 0;
    for (i, e) in out.iter().enumerate() {
        // lerobot looks an episode up by position: episode_index must be it.
        if e.episode_index != i as u64 {
            return Err(invalid(&dir, format!("episode_index {} at position {i}: episodes must be numbered 0, 1, 2, ...", e.episode_index)));
        }
        if e.dataset_from_index != next_row {
            return Err(invalid(&dir, format!("episode {i} starts at row {}, the one before ends at {next_row}", e.dataset_from_index)));
        }
        next_row = e.dataset_to_index;
    }
    Ok(out)
}
