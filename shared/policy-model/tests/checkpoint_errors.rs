//! Every way a checkpoint folder can be wrong fails at load (or warm-up) with a message that
//! names the file and the tensor or field. Each test corrupts a copy of the station's checkpoint.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use policy_model::{Checkpoint, DiffusionPolicy, PolicyError};

fn source() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/policies/tiny-untrained")
}

/// A copy of the checkpoint in a fresh temporary folder, removed on drop.
struct Copy(PathBuf);

impl Copy {
    fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("policy-ckpt-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        for f in ["config.json", "model.safetensors", "normalization.json"] {
            std::fs::copy(source().join(f), dir.join(f)).unwrap();
        }
        Self(dir)
    }
    fn file(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
    fn edit_weights(&self, f: impl FnOnce(&mut HashMap<String, Tensor>)) {
        let path = self.file("model.safetensors");
        let mut ts = candle_core::safetensors::load(&path, &Device::Cpu).unwrap();
        f(&mut ts);
        candle_core::safetensors::save(&ts, &path).unwrap();
    }
    fn edit_json(&self, name: &str, f: impl FnOnce(&mut serde_json::Value)) {
        let path = self.file(name);
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        f(&mut v);
        std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    }
    fn load_err(&self) -> PolicyError {
        match DiffusionPolicy::load(&self.0, &Device::Cpu, DType::F32) {
            Ok(_) => panic!("corrupt checkpoint {} loaded", self.0.display()),
            Err(e) => e,
        }
    }
}

impl Drop for Copy {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Changes one field of a JSON file.
type Edit = Box<dyn Fn(&mut serde_json::Value)>;

fn assert_mentions(err: &PolicyError, parts: &[&str]) {
    let msg = err.to_string();
    for p in parts {
        assert!(msg.contains(p), "message {msg:?} does not mention {p:?}");
    }
}

#[test]
fn the_unmodified_copy_loads() {
    let c = Copy::new("ok");
    DiffusionPolicy::load(&c.0, &Device::Cpu, DType::F32).unwrap();
}

#[test]
fn missing_folder() {
    let dir = std::env::temp_dir().join(format!("policy-ckpt-{}-absent", std::process::id()));
    let err = DiffusionPolicy::load(&dir, &Device::Cpu, DType::F32)
        .err()
        .unwrap();
    assert!(matches!(err, PolicyError::Io { .. }), "{err:?}");
    assert_mentions(&err, &[&dir.display().to_string()]);
}

#[test]
fn missing_files() {
    for f in ["config.json", "model.safetensors", "normalization.json"] {
        let c = Copy::new(&format!("missing-{f}"));
        std::fs::remove_file(c.file(f)).unwrap();
        let err = c.load_err();
        assert!(matches!(err, PolicyError::Io { .. }), "{err:?}");
        assert_mentions(&err, &[f]);
    }
}

#[test]
fn bad_json_names_file_line_and_column() {
    let c = Copy::new("bad-json");
    let text = std::fs::read_to_string(c.file("config.json")).unwrap();
    // Drop the comma after the name: line 2 ends without it.
    let broken = text.replacen("\"tiny-untrained\",", "\"tiny-untrained\"", 1);
    assert_ne!(broken, text);
    std::fs::write(c.file("config.json"), broken).unwrap();
    match c.load_err() {
        PolicyError::Json {
            path, line, column, ..
        } => {
            assert!(path.ends_with("config.json"));
            assert_eq!(line, 3, "the next key is on line 3");
            assert!(column > 0);
        }
        e => panic!("{e:?}"),
    }
}

#[test]
fn wrong_config_fields_are_named() {
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "action-dim",
            Box::new(|v| v["action_dim"] = 24.into()),
            "action_dim",
        ),
        (
            "state-dim",
            Box::new(|v| v["state_dim"] = 7.into()),
            "state_dim",
        ),
        (
            "no-cameras",
            Box::new(|v| v["cameras"] = serde_json::json!([])),
            "cameras",
        ),
        (
            "twice",
            Box::new(|v| v["cameras"] = serde_json::json!(["a", "b", "a"])),
            "cameras[2]",
        ),
        (
            "steps",
            Box::new(|v| v["diffusion"]["num_inference_steps"] = 101.into()),
            "diffusion.num_inference_steps",
        ),
        (
            "horizon",
            Box::new(|v| v["action_horizon"] = 47.into()),
            "action_horizon",
        ),
        (
            // n_groups 4 divides 36, the final block's fixed 8 groups do not.
            "final-groups",
            Box::new(|v| {
                v["unet"]["n_groups"] = 4.into();
                v["unet"]["down_dims"] = serde_json::json!([36, 64]);
            }),
            "unet.down_dims[0]",
        ),
        (
            "image-size",
            Box::new(|v| v["image"]["out_size"] = 96.into()),
            "image.out_size",
        ),
        (
            "proj",
            Box::new(|v| v["state_projection"] = 0.into()),
            "state_projection",
        ),
        (
            "vision-file",
            Box::new(|v| v["vision_weights"] = "../clip.safetensors".into()),
            "vision_weights",
        ),
    ];
    for (tag, edit, field) in cases {
        let c = Copy::new(tag);
        c.edit_json("config.json", edit);
        let err = c.load_err();
        assert!(matches!(err, PolicyError::Config { .. }), "{tag}: {err:?}");
        assert_mentions(&err, &["config.json", &format!("`{field}`")]);
    }
}

#[test]
fn unknown_config_field_is_refused() {
    let c = Copy::new("unknown-field");
    c.edit_json("config.json", |v| v["action_dims"] = 25.into());
    let err = c.load_err();
    assert!(matches!(err, PolicyError::Json { .. }), "{err:?}");
    assert_mentions(&err, &["config.json", "action_dims"]);
}

#[test]
fn missing_tensor() {
    let c = Copy::new("missing-tensor");
    c.edit_weights(|ts| {
        ts.remove("unet.final_conv.1.bias").unwrap();
    });
    let err = c.load_err();
    assert!(matches!(err, PolicyError::MissingTensor { .. }), "{err:?}");
    assert_mentions(&err, &["model.safetensors", "unet.final_conv.1.bias"]);
}

#[test]
fn wrong_shape() {
    let c = Copy::new("shape");
    let name = "vision_model.encoder.layers.1.mlp.fc1.weight";
    c.edit_weights(|ts| {
        ts.insert(
            name.into(),
            Tensor::zeros((127, 64), DType::F32, &Device::Cpu).unwrap(),
        );
    });
    let err = c.load_err();
    assert!(matches!(err, PolicyError::ShapeMismatch { .. }), "{err:?}");
    assert_mentions(&err, &["model.safetensors", name, "[127, 64]", "[128, 64]"]);
}

#[test]
fn unexpected_tensor() {
    let c = Copy::new("unexpected");
    c.edit_weights(|ts| {
        ts.insert(
            "state_proj.weight".into(),
            Tensor::zeros((8, 25), DType::F32, &Device::Cpu).unwrap(),
        );
    });
    let err = c.load_err();
    assert!(
        matches!(err, PolicyError::UnexpectedTensor { .. }),
        "{err:?}"
    );
    assert_mentions(&err, &["model.safetensors", "state_proj.weight"]);
}

#[test]
fn unsupported_dtype() {
    let c = Copy::new("dtype");
    let name = "unet.mid_modules.0.blocks.0.block.0.bias";
    c.edit_weights(|ts| {
        let t = ts[name].to_dtype(DType::I64).unwrap();
        ts.insert(name.into(), t);
    });
    let err = c.load_err();
    assert!(
        matches!(err, PolicyError::UnsupportedDtype { .. }),
        "{err:?}"
    );
    assert_mentions(&err, &["model.safetensors", name, "I64"]);
}

#[test]
fn half_precision_files_load() {
    let c = Copy::new("f16");
    c.edit_weights(|ts| {
        for t in ts.values_mut() {
            *t = t.to_dtype(DType::F16).unwrap();
        }
    });
    let p = DiffusionPolicy::load(&c.0, &Device::Cpu, DType::F32).unwrap();
    p.warm_up(1).unwrap();
}

#[test]
fn truncated_weights() {
    let c = Copy::new("truncated");
    let path = c.file("model.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let err = c.load_err();
    assert!(matches!(err, PolicyError::Weights { .. }), "{err:?}");
    assert_mentions(&err, &["model.safetensors"]);
}

#[test]
fn nan_weights_refused_by_warm_up_and_found_by_scan() {
    let c = Copy::new("nan");
    let name = "unet.final_conv.1.weight";
    c.edit_weights(|ts| {
        let t = (ts[name].clone() * f64::NAN).unwrap();
        ts.insert(name.into(), t);
    });
    let policy =
        DiffusionPolicy::load(&c.0, &Device::Cpu, DType::F32).expect("NaN is not a load error");
    let err = policy.warm_up(1).unwrap_err();
    assert!(matches!(err, PolicyError::NonFinite { .. }), "{err:?}");
    assert_mentions(&err, &["warm-up", "tiny-untrained@"]);
    let ckpt = Checkpoint::open(&c.0).unwrap();
    let (file, tensor) = ckpt.find_non_finite().unwrap().expect("NaN found");
    assert!(file.ends_with("model.safetensors"));
    assert_eq!(tensor, name);
}

#[test]
fn bad_normalization_fields_are_named() {
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "short",
            Box::new(|v| {
                v["state"]["min"].as_array_mut().unwrap().pop();
            }),
            "state.min",
        ),
        (
            "order",
            Box::new(|v| v["action"]["min"][3] = 5.0.into()),
            "action.min[3]",
        ),
        // 1e39 overflows f32 to infinity.
        (
            "inf",
            Box::new(|v| v["action"]["max"][7] = 1e39.into()),
            "action.max[7]",
        ),
    ];
    for (tag, edit, field) in cases {
        let c = Copy::new(&format!("norm-{tag}"));
        c.edit_json("normalization.json", edit);
        let err = c.load_err();
        assert_mentions(&err, &["normalization.json", field]);
    }
}

#[test]
fn missing_vision_file_is_named() {
    let c = Copy::new("vision-file");
    c.edit_json("config.json", |v| {
        v["vision_weights"] = "clip.safetensors".into()
    });
    let err = c.load_err();
    assert!(matches!(err, PolicyError::Io { .. }), "{err:?}");
    assert_mentions(&err, &["clip.safetensors"]);
}

#[test]
fn vision_tower_in_both_files_is_refused() {
    // With vision_weights set, model.safetensors must not carry an unused second tower.
    let c = Copy::new("two-towers");
    let policy_file = c.file("model.safetensors");
    std::fs::copy(&policy_file, c.file("clip.safetensors")).unwrap();
    c.edit_json("config.json", |v| {
        v["vision_weights"] = "clip.safetensors".into()
    });
    let err = c.load_err();
    assert!(
        matches!(err, PolicyError::UnexpectedTensor { .. }),
        "{err:?}"
    );
    assert_mentions(&err, &["model.safetensors", "vision_model."]);
}
