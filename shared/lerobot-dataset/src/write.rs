//! Writing a LeRobot v3.0 dataset: episodes one after another, each a run of rows (its vector
//! features) and, per camera, as many RGB frames, encoded as they come. Nothing is written over:
//! the folder must be new.

use crate::info::{self, CHUNKS_SIZE, DATA_FILES_SIZE_IN_MB, Feature, Info, VIDEO_FILES_SIZE_IN_MB};
use crate::stats::{ImageStats, VectorStats};
use crate::table::TableBuilder;
use crate::video::{VideoCodec, VideoEncoder};
use crate::{LeRobotError, Result, io_err};
use serde_json::json;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A float32 vector per frame, with a name for each entry.
#[derive(Debug, Clone)]
pub struct VectorFeature {
    pub key: String,
    pub names: Vec<String>,
}

/// A camera stream (RGB8).
#[derive(Debug, Clone)]
pub struct VideoFeature {
    pub key: String,
    pub width: u32,
    pub height: u32,
}

#[derive(Debug, Clone, Copy)]
pub struct EpisodeSummary {
    pub episode_index: u64,
    pub frames: u64,
}

struct OpenEpisode {
    task_index: usize,
    rows: u64,
    encoders: Vec<VideoEncoder>,
    video_paths: Vec<PathBuf>,
    vectors: Vec<VectorStats>,
    images: Vec<ImageStats>,
}

struct EpisodeRecord {
    task_index: usize,
    from: u64,
    length: u64,
    vectors: Vec<VectorStats>,
    images: Vec<ImageStats>,
}

pub struct DatasetWriter {
    root: PathBuf,
    fps: u32,
    robot_type: Option<String>,
    vectors: Vec<VectorFeature>,
    videos: Vec<VideoFeature>,
    codec: VideoCodec,
    tasks: Vec<String>,
    /// Every row of every episode so far, per vector feature, row-major.
    values: Vec<Vec<f32>>,
    frame_index: Vec<i64>,
    episodes: Vec<EpisodeRecord>,
    open: Option<OpenEpisode>,
}

fn usage(message: impl Into<String>) -> LeRobotError {
    LeRobotError::Usage(message.into())
}

impl DatasetWriter {
    /// A new dataset in `root`, which must not exist yet (or be an empty folder).
    pub fn create(
        root: &Path,
        fps: u32,
        robot_type: Option<&str>,
        vectors: Vec<VectorFeature>,
        videos: Vec<VideoFeature>,
        codec: VideoCodec,
    ) -> Result<Self> {
        if fps == 0 {
            return Err(usage("fps must be at least 1"));
        }
        if root.exists() {
            let empty = std::fs::read_dir(root)
                .map_err(io_err(root))?
                .next()
                .is_none();
            if !empty {
                return Err(LeRobotError::Invalid {
                    path: root.to_path_buf(),
                    message: "already exists and is not empty: a dataset is never written over".into(),
                });
            }
        }
        let mut seen = std::collections::BTreeSet::new();
        for k in vectors.iter().map(|v| &v.key).chain(videos.iter().map(|v| &v.key)) {
            if info::DEFAULT_FEATURES.iter().any(|(d, _)| d == k) || !seen.insert(k.clone()) {
                return Err(usage(format!("feature `{k}` named twice")));
            }
        }
        std::fs::create_dir_all(root).map_err(io_err(root))?;
        Ok(Self {
            root: root.to_path_buf(),
            fps,
            robot_type: robot_type.map(str::to_string),
            values: vec![Vec::new(); vectors.len()],
            vectors,
            videos,
            codec,
            tasks: Vec::new(),
            frame_index: Vec::new(),
            episodes: Vec::new(),
            open: None,
        })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    fn video_path(&self, key: &str, n: u64) -> PathBuf {
        let (chunk, file) = info::chunk_file(n, CHUNKS_SIZE);
        self.root
            .join(info::fill(info::VIDEO_PATH, Some(key), chunk, file))
    }

    /// Starts the next episode, of `task` (a natural-language string, as lerobot keeps it).
    pub fn begin_episode(&mut self, task: &str) -> Result<()> {
        if self.open.is_some() {
            return Err(usage("an episode is already open"));
        }
        let task_index = match self.tasks.iter().position(|t| t == task) {
            Some(i) => i,
            None => {
                self.tasks.push(task.to_string());
                self.tasks.len() - 1
            }
        };
        let n = self.episodes.len() as u64;
        let mut encoders = Vec::new();
        let mut video_paths = Vec::new();
        for v in &self.videos {
            let path = self.video_path(&v.key, n);
            encoders.push(VideoEncoder::start(&path, v.width, v.height, self.fps, self.codec)?);
            video_paths.push(path);
        }
        self.open = Some(OpenEpisode {
            task_index,
            rows: 0,
            encoders,
            video_paths,
            vectors: self.vectors.iter().map(|v| VectorStats::new(v.names.len())).collect(),
            images: vec![ImageStats::default(); self.videos.len()],
        });
        Ok(())
    }

    /// One frame's vector features, in the order they were declared.
    pub fn push_row(&mut self, row: &[&[f32]]) -> Result<()> {
        let open = self.open.as_mut().ok_or_else(|| usage("no episode is open"))?;
        if row.len() != self.vectors.len() {
            return Err(usage(format!("{} vectors, the dataset has {}", row.len(), self.vectors.len())));
        }
        for ((v, spec), (values, stats)) in row
            .iter()
            .zip(&self.vectors)
            .zip(self.values.iter_mut().zip(&mut open.vectors))
        {
            if v.len() != spec.names.len() {
                return Err(usage(format!(
                    "feature `{}`: {} numbers, expected {}",
                    spec.key,
                    v.len(),
                    spec.names.len()
                )));
            }
            values.extend_from_slice(v);
            stats.push(&v.iter().map(|&x| x as f64).collect::<Vec<_>>());
        }
        self.frame_index.push(open.rows as i64);
        open.rows += 1;
        Ok(())
    }

    /// The next frame of camera `camera` (declaration order), RGB8 rows packed.
    pub fn push_image(&mut self, camera: usize, rgb: &[u8]) -> Result<()> {
        let open = self.open.as_mut().ok_or_else(|| usage("no episode is open"))?;
        let enc = open
            .encoders
            .get_mut(camera)
            .ok_or_else(|| usage(format!("no camera {camera}")))?;
        enc.push(rgb)?;
        open.images[camera].push_rgb(rgb);
        Ok(())
    }

    /// Ends the open episode: every camera must have one frame per row.
    pub fn end_episode(&mut self) -> Result<EpisodeSummary> {
        let open = self.open.take().ok_or_else(|| usage("no episode is open"))?;
        let rows = open.rows;
        let short = open
            .encoders
            .iter()
            .zip(&self.videos)
            .find(|(enc, _)| enc.frames() != rows)
            .map(|(enc, v)| format!("camera `{}`: {} frames for {rows} rows", v.key, enc.frames()));
        if let Some(why) = short.or_else(|| (rows == 0).then(|| "an episode of no frames".to_string())) {
            // The encoders stop (dropped) before their files go.
            drop(open.encoders);
            self.discard(open.video_paths, rows);
            return Err(usage(why));
        }
        for enc in open.encoders {
            enc.finish()?;
        }
        let from = self.frame_index.len() as u64 - rows;
        let n = self.episodes.len() as u64;
        self.episodes.push(EpisodeRecord {
            task_index: open.task_index,
            from,
            length: rows,
            vectors: open.vectors,
            images: open.images,
        });
        Ok(EpisodeSummary {
            episode_index: n,
            frames: rows,
        })
    }

    /// Drops the open episode (its rows and video files), as if it had never begun.
    pub fn abort_episode(&mut self) {
        if let Some(open) = self.open.take() {
            let rows = open.rows;
            drop(open.encoders);
            self.discard(open.video_paths, rows);
        }
    }

    fn discard(&mut self, video_paths: Vec<PathBuf>, rows: u64) {
        for p in video_paths {
            let _ = std::fs::remove_file(p);
        }
        let keep = self.frame_index.len() - rows as usize;
        self.frame_index.truncate(keep);
        for (values, spec) in self.values.iter_mut().zip(&self.vectors) {
            values.truncate(keep * spec.names.len());
        }
    }

    fn features(&self) -> BTreeMap<String, Feature> {
        let mut f = BTreeMap::new();
        for v in &self.vectors {
            f.insert(
                v.key.clone(),
                Feature {
                    dtype: "float32".into(),
                    shape: vec![v.names.len()],
                    names: Some(json!(v.names)),
                    info: None,
                },
            );
        }
        for v in &self.videos {
            f.insert(
                v.key.clone(),
                Feature {
                    dtype: "video".into(),
                    shape: vec![v.height as usize, v.width as usize, 3],
                    names: Some(json!(["height", "width", "channels"])),
                    info: Some(json!({
                        "video.height": v.height,
                        "video.width": v.width,
                        "video.codec": self.codec.name(),
                        "video.pix_fmt": "yuv420p",
                        "video.is_depth_map": false,
                        "video.fps": self.fps,
                        "video.channels": 3,
                        "has_audio": false,
                    })),
                },
            );
        }
        for (name, dtype) in info::DEFAULT_FEATURES {
            f.insert(
                name.into(),
                Feature {
                    dtype: dtype.into(),
                    shape: vec![1],
                    names: None,
                    info: None,
                },
            );
        }
        f
    }

    /// Writes the tables, the statistics and info.json; the dataset is complete after this.
    pub fn finish(mut self) -> Result<Info> {
        self.abort_episode();
        if self.episodes.is_empty() {
            return Err(usage("a dataset of no episodes"));
        }
        let fps = self.fps as f64;
        let total = self.frame_index.len();

        // Data files: whole episodes, a new file when one would pass lerobot's 100 MB.
        let row_bytes: usize = self.vectors.iter().map(|v| v.names.len() * 4).sum::<usize>() + 36;
        let max_rows = (DATA_FILES_SIZE_IN_MB as usize * 1024 * 1024 / row_bytes).max(1);
        let mut data_file_of = Vec::with_capacity(self.episodes.len());
        let mut files: Vec<(u64, u64)> = Vec::new(); // (from, to) rows per file
        for ep in &self.episodes {
            match files.last_mut() {
                Some((from, to)) if (*to - *from + ep.length) as usize <= max_rows => *to += ep.length,
                _ => files.push((ep.from, ep.from + ep.length)),
            }
            data_file_of.push(files.len() as u64 - 1);
        }
        let mut episode_of_row = vec![0i64; total];
        let mut task_of_row = vec![0i64; total];
        for (i, ep) in self.episodes.iter().enumerate() {
            for r in ep.from..ep.from + ep.length {
                episode_of_row[r as usize] = i as i64;
                task_of_row[r as usize] = ep.task_index as i64;
            }
        }
        for (n, (from, to)) in files.iter().enumerate() {
            let (from, to) = (*from as usize, *to as usize);
            let (chunk, file) = info::chunk_file(n as u64, CHUNKS_SIZE);
            let mut t = TableBuilder::default();
            for (spec, values) in self.vectors.iter().zip(&self.values) {
                let w = spec.names.len();
                t.vector_f32(&spec.key, w, values[from * w..to * w].to_vec());
            }
            let frames = &self.frame_index[from..to];
            // Timestamps on the grid: frame k at k / fps (the export resamples to it).
            t.float32("timestamp", frames.iter().map(|&k| (k as f64 / fps) as f32).collect());
            t.int64("frame_index", frames.to_vec());
            t.int64("episode_index", episode_of_row[from..to].to_vec());
            t.int64("index", (from as i64..to as i64).collect());
            t.int64("task_index", task_of_row[from..to].to_vec());
            t.write(&self.root.join(info::fill(info::DATA_PATH, None, chunk, file)))?;
        }

        self.write_tasks()?;
        self.write_episodes(&data_file_of)?;
        self.write_stats(&episode_of_row, &task_of_row)?;

        let info = Info {
            codebase_version: info::CODEBASE_VERSION.into(),
            robot_type: self.robot_type.clone(),
            total_episodes: self.episodes.len() as u64,
            total_frames: total as u64,
            total_tasks: self.tasks.len() as u64,
            chunks_size: CHUNKS_SIZE,
            data_files_size_in_mb: DATA_FILES_SIZE_IN_MB,
            video_files_size_in_mb: VIDEO_FILES_SIZE_IN_MB,
            fps: self.fps,
            splits: BTreeMap::from([("train".into(), format!("0:{}", self.episodes.len()))]),
            data_path: info::DATA_PATH.into(),
            video_path: (!self.videos.is_empty()).then(|| info::VIDEO_PATH.into()),
            features: self.features(),
        };
        write_json(&self.root.join(info::INFO_PATH), &serde_json::to_value(&info).expect("plain data"))?;
        Ok(info)
    }

    /// `meta/tasks.parquet`: the task strings as the pandas index (lerobot reads the task of a
    /// frame as `tasks.iloc[task_index].name`; without the pandas metadata the index would be
    /// the row number and every task would silently become "0", "1", ...).
    fn write_tasks(&self) -> Result<()> {
        let mut t = TableBuilder::default();
        t.int64("task_index", (0..self.tasks.len() as i64).collect());
        t.string("__index_level_0__", self.tasks.clone());
        let pandas = json!({
            "index_columns": ["__index_level_0__"],
            "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
                {"name": null, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object", "metadata": null},
            ],
            "creator": {"library": "pyarrow", "version": "21.0.0"},
            "pandas_version": "2.2.3",
        });
        t.metadata("pandas", pandas.to_string());
        t.write(&self.root.join(info::TASKS_PATH))
    }

    fn write_episodes(&self, data_file_of: &[u64]) -> Result<()> {
        let n = self.episodes.len();
        let fps = self.fps as f64;
        let mut t = TableBuilder::default();
        t.int64("episode_index", (0..n as i64).collect());
        t.string_lists(
            "tasks",
            &self
                .episodes
                .iter()
                .map(|e| vec![self.tasks[e.task_index].clone()])
                .collect::<Vec<_>>(),
        );
        t.int64("length", self.episodes.iter().map(|e| e.length as i64).collect());
        let (chunks, files): (Vec<i64>, Vec<i64>) = data_file_of
            .iter()
            .map(|&f| {
                let (c, x) = info::chunk_file(f, CHUNKS_SIZE);
                (c as i64, x as i64)
            })
            .unzip();
        t.int64("data/chunk_index", chunks);
        t.int64("data/file_index", files);
        t.int64("dataset_from_index", self.episodes.iter().map(|e| e.from as i64).collect());
        t.int64(
            "dataset_to_index",
            self.episodes.iter().map(|e| (e.from + e.length) as i64).collect(),
        );
        for v in &self.videos {
            // One video file per camera and episode: episode n's is the n-th.
            let (c, f): (Vec<i64>, Vec<i64>) = (0..n as u64)
                .map(|e| {
                    let (c, f) = info::chunk_file(e, CHUNKS_SIZE);
                    (c as i64, f as i64)
                })
                .unzip();
            t.int64(&format!("videos/{}/chunk_index", v.key), c);
            t.int64(&format!("videos/{}/file_index", v.key), f);
            // One file per episode: each starts at 0.
            t.float64(&format!("videos/{}/from_timestamp", v.key), vec![0.0; n]);
            t.float64(
                &format!("videos/{}/to_timestamp", v.key),
                self.episodes.iter().map(|e| e.length as f64 / fps).collect(),
            );
        }
        t.int64("meta/episodes/chunk_index", vec![0; n]);
        t.int64("meta/episodes/file_index", vec![0; n]);
        // Per-episode statistics of the vector features (lerobot drops `stats/*` when it loads
        // this table; its aggregate is meta/stats.json).
        for (i, spec) in self.vectors.iter().enumerate() {
            let per: Vec<Vec<(&str, Vec<f64>)>> = self.episodes.iter().map(|e| e.vectors[i].summary()).collect();
            for (k, (key, _)) in per[0].iter().enumerate() {
                let rows: Vec<Vec<f64>> = per.iter().map(|s| s[k].1.clone()).collect();
                t.f64_lists(&format!("stats/{}/{key}", spec.key), &rows);
            }
            t.i64_lists(
                &format!("stats/{}/count", spec.key),
                &self.episodes.iter().map(|e| vec![e.length as i64]).collect::<Vec<_>>(),
            );
        }
        t.write(&self.root.join(info::EPISODES_PATH))
    }

    fn write_stats(&self, episode_of_row: &[i64], task_of_row: &[i64]) -> Result<()> {
        let mut out = serde_json::Map::new();
        for (i, spec) in self.vectors.iter().enumerate() {
            let mut all = VectorStats::new(spec.names.len());
            for e in &self.episodes {
                all.extend(&e.vectors[i]);
            }
            out.insert(spec.key.clone(), all.to_json());
        }
        for (i, spec) in self.videos.iter().enumerate() {
            let mut all = ImageStats::default();
            for e in &self.episodes {
                all.extend(&e.images[i]);
            }
            out.insert(spec.key.clone(), all.to_json());
        }
        let scalar = |values: Vec<f64>| {
            let mut s = VectorStats::new(1);
            for v in values {
                s.push(&[v]);
            }
            s.to_json()
        };
        let fps = self.fps as f64;
        out.insert("timestamp".into(), scalar(self.frame_index.iter().map(|&k| k as f64 / fps).collect()));
        out.insert("frame_index".into(), scalar(self.frame_index.iter().map(|&k| k as f64).collect()));
        out.insert("episode_index".into(), scalar(episode_of_row.iter().map(|&k| k as f64).collect()));
        out.insert("index".into(), scalar((0..self.frame_index.len()).map(|k| k as f64).collect()));
        out.insert("task_index".into(), scalar(task_of_row.iter().map(|&k| k as f64).collect()));
        write_json(&self.root.join(info::STATS_PATH), &serde_json::Value::Object(out))
    }
}

fn write_json(path: &Path, value: &serde_json::Value) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    let part = path.with_extension("json.part");
    let text = serde_json::to_string_pretty(value).expect("plain data");
    std::fs::write(&part, text).map_err(io_err(&part))?;
    std::fs::rename(&part, path).map_err(io_err(path))
}
