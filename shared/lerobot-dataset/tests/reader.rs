//! The reader refuses what lerobot would silently misread, naming the file and what is wrong.

use lerobot_dataset::{Dataset, DatasetWriter, VectorFeature, VideoCodec};
use std::path::{Path, PathBuf};

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("lerobot-reader-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Two episodes of two tasks, no cameras.
fn small(root: &Path) {
    let mut w = DatasetWriter::create(
        root,
        10,
        Some("test"),
        vec![VectorFeature { key: "observation.state".into(), names: vec!["a".into(), "b".into()] }],
        vec![],
        VideoCodec::H264,
    )
    .unwrap();
    for (task, n) in [("pick", 5), ("place", 7)] {
        w.begin_episode(task).unwrap();
        for k in 0..n {
            w.push_row(&[&[k as f32, -(k as f32)]]).unwrap();
        }
        w.end_episode().unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn a_written_dataset_reads_back_whole() {
    let root = temp_dir("ok");
    small(&root);
    let ds = Dataset::open(&root).unwrap();
    assert_eq!(ds.tasks, vec!["pick", "place"]);
    assert_eq!(ds.episodes.len(), 2);
    assert_eq!((ds.episodes[1].dataset_from_index, ds.episodes[1].length), (5, 7));
    let f = ds.frames().unwrap();
    assert_eq!(f.len, 12);
    assert_eq!(f.row("observation.state", 8).unwrap(), &[3.0, -3.0]);
    assert_eq!(f.task_index[8], 1);
    assert!((f.timestamp[8] - 0.3).abs() < 1e-6);
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn tasks_without_their_pandas_index_are_refused() {
    let root = temp_dir("tasks");
    small(&root);
    // What a careless writer leaves: task_index alone, the strings lost.
    let path = root.join("meta/tasks.parquet");
    let file = std::fs::File::create(&path).unwrap();
    let schema = std::sync::Arc::new(arrow_schema::Schema::new(vec![arrow_schema::Field::new(
        "task_index",
        arrow_schema::DataType::Int64,
        false,
    )]));
    let batch = arrow_array::RecordBatch::try_new(
        schema.clone(),
        vec![std::sync::Arc::new(arrow_array::Int64Array::from(vec![0i64, 1]))],
    )
    .unwrap();
    let mut w = parquet::arrow::ArrowWriter::try_new(file, schema, None).unwrap();
    w.write(&batch).unwrap();
    w.close().unwrap();
    let err = Dataset::open(&root).unwrap_err().to_string();
    assert!(err.contains("tasks.parquet") && err.contains("row number"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn total_frames_that_disagree_with_the_episodes_are_refused() {
    let root = temp_dir("total");
    small(&root);
    let info = root.join("meta/info.json");
    let text = std::fs::read_to_string(&info).unwrap().replace("\"total_frames\": 12", "\"total_frames\": 11");
    std::fs::write(&info, text).unwrap();
    let err = Dataset::open(&root).unwrap_err().to_string();
    assert!(err.contains("info.json") && err.contains("total_frames 11"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_dataset_is_never_written_over() {
    let root = temp_dir("over");
    small(&root);
    let err = DatasetWriter::create(&root, 10, None, vec![], vec![], VideoCodec::H264)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("never written over"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}
