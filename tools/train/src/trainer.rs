//! One training run: the variables, AdamW, the EMA, the learning-rate schedule, the data order,
//! and the checkpoint folder each save writes (a policy checkpoint the station loads, plus the
//! state an exact resume needs).
//!
//! ```text
//! <checkpoint>/config.json, model.safetensors, normalization.json   the policy (EMA weights)
//! <checkpoint>/training_state.json          step, the run's config, the dataset, the history
//! <checkpoint>/training_state.safetensors   param.* / m.* / v.* / ema.* of every variable, f32
//! ```
//!
//! Step `k` trains on batch `k mod E` of epoch `k / E` (`E` batches an epoch) of a permutation
//! drawn from the seed and the epoch, with augmentation and noise drawn from the seed and `k`: a
//! run resumed at step `k` from its checkpoint computes exactly what the uninterrupted run does.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use candle_core::{DType, Device, Shape, Tensor, Var};
use candle_nn::VarBuilder;
use candle_nn::var_builder::SimpleBackend;
use policy_model::schedule::DdpmSchedule;
use policy_model::training::policy_loss;
use policy_model::{PolicyConfig, PolicyError, PolicyNetworks};
use policy_samples::SampleRef;
use serde::{Deserialize, Serialize};

use crate::adamw::{AdamW, clip_grad_norm};
use crate::config::TrainConfig;
use crate::data::{DataError, Stream, TrainingSet, permutation, rng};
use crate::ema::Ema;
use crate::schedule::CosineWithWarmup;

pub const STATE_FILE: &str = "training_state.json";
pub const STATE_TENSORS: &str = "training_state.safetensors";

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Policy(#[from] PolicyError),
    #[error("{context}: {source}")]
    Candle {
        context: String,
        source: candle_core::Error,
    },
    #[error("{path}: {message}")]
    File { path: PathBuf, message: String },
    #[error("training config: {0}")]
    Config(String),
    #[error("the loss is {loss} at step {step}: training diverged (lower the learning rate?)")]
    NonFinite { step: u64, loss: f64 },
    #[error("resume from {path}: {message}")]
    Resume { path: PathBuf, message: String },
}

trait Context<T> {
    fn ctx(self, what: impl FnOnce() -> String) -> Result<T, TrainError>;
}

impl<T> Context<T> for candle_core::Result<T> {
    fn ctx(self, what: impl FnOnce() -> String) -> Result<T, TrainError> {
        self.map_err(|source| TrainError::Candle {
            context: what(),
            source,
        })
    }
}

/// The trained variables as a builder backend: each read is the variable cast to the builder's
/// dtype (a differentiable op, so bf16 networks train f32 weights), and an unknown name is an
/// error instead of a fresh variable.
struct TrainedVars(HashMap<String, Tensor>);

impl SimpleBackend for TrainedVars {
    fn get(
        &self,
        s: Shape,
        name: &str,
        _: candle_nn::Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        let t = self
            .0
            .get(name)
            .ok_or_else(|| candle_core::Error::CannotFindTensor { path: name.into() })?;
        if t.shape() != &s {
            candle_core::bail!("shape mismatch on {name}: {s:?} <> {:?}", t.shape());
        }
        t.to_device(dev)?.to_dtype(dtype)
    }

    fn get_unchecked(&self, name: &str, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        let t = self
            .0
            .get(name)
            .ok_or_else(|| candle_core::Error::CannotFindTensor { path: name.into() })?;
        t.to_device(dev)?.to_dtype(dtype)
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.0.contains_key(name)
    }
}

/// Where the data of a run came from, checked again on resume.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetInfo {
    pub source: String,
    pub episodes: usize,
    pub frames: usize,
    pub train_episodes: Vec<usize>,
    pub val_episodes: Vec<usize>,
}

impl DatasetInfo {
    pub fn of(source: &str, data: &TrainingSet) -> Self {
        let index = |v: &[usize]| v.iter().map(|&i| data.episodes[i].index).collect();
        Self {
            source: source.to_string(),
            episodes: data.episodes.len(),
            frames: data.episodes.iter().map(|e| e.len()).sum(),
            train_episodes: index(&data.train_episodes),
            val_episodes: index(&data.val_episodes),
        }
    }
}

/// One logged point of the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogEntry {
    pub step: u64,
    pub epoch: u64,
    pub loss: f64,
    pub lr: f64,
    pub grad_norm: f64,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub val_loss: Option<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SavedState {
    /// Optimizer steps done.
    step: u64,
    total_steps: u64,
    steps_per_epoch: u64,
    config: TrainConfig,
    /// The policy's config as trained (the checkpoint's config.json has the same).
    policy: PolicyConfig,
    dataset: DatasetInfo,
    ema_updates: u64,
    history: Vec<LogEntry>,
}

/// Where the time of one optimizer step went.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepTimes {
    /// Batch assembly: crops, colour jitter, normalisation, noise and timesteps.
    pub batch: Duration,
    /// The networks built again from the variables.
    pub rebuild: Duration,
    /// The loss, read back as a number.
    pub forward: Duration,
    pub backward: Duration,
    /// Gradient clip, AdamW and the EMA.
    pub update: Duration,
}

/// What one optimizer step reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepStats {
    pub step: u64,
    pub epoch: u64,
    pub loss: f64,
    pub lr: f64,
    pub grad_norm: f64,
}

pub struct Trainer {
    pub config: TrainConfig,
    pub policy: PolicyConfig,
    pub dataset: DatasetInfo,
    device: Device,
    compute: DType,
    names: Vec<String>,
    vars: Vec<Var>,
    opt: AdamW,
    ema: Option<Ema>,
    schedule: CosineWithWarmup,
    ddpm: DdpmSchedule,
    /// Optimizer steps done.
    pub step: u64,
    pub total_steps: u64,
    pub steps_per_epoch: u64,
    pub history: Vec<LogEntry>,
}

impl Trainer {
    /// A new run from `weights` (every tensor of `policy`, e.g. a random or a pretrained
    /// checkpoint's).
    pub fn new(
        config: TrainConfig,
        mut policy: PolicyConfig,
        weights: HashMap<String, Tensor>,
        data: &TrainingSet,
        dataset: DatasetInfo,
        device: &Device,
    ) -> Result<Self, TrainError> {
        config.validate().map_err(TrainError::Config)?;
        // The checkpoint carries its own (fine-tuned) vision tower and serves the crop trained on.
        policy.vision_weights = None;
        policy.image.crop = config.crop;
        policy.validate()?;
        let expected = policy_model::checkpoint::vision_tensors(&policy)
            .into_iter()
            .chain(policy_model::checkpoint::head_tensors(&policy));
        let mut names = Vec::new();
        let mut vars = Vec::new();
        for (name, shape) in expected {
            let t = weights.get(&name).ok_or_else(|| {
                TrainError::Config(format!("the initial weights have no tensor `{name}`"))
            })?;
            if t.dims() != shape.as_slice() {
                return Err(TrainError::Config(format!(
                    "initial tensor `{name}` has shape {:?}, the policy config builds {shape:?}",
                    t.dims()
                )));
            }
            let t = t
                .to_dtype(DType::F32)
                .and_then(|t| t.to_device(device))
                .ctx(|| format!("placing {name}"))?;
            vars.push(Var::from_tensor(&t).ctx(|| format!("variable {name}"))?);
            names.push(name);
        }
        // Name order: the state file and the moments line up run after run.
        let mut order: Vec<usize> = (0..names.len()).collect();
        order.sort_by(|&a, &b| names[a].cmp(&names[b]));
        let names: Vec<String> = order.iter().map(|&i| names[i].clone()).collect();
        let vars: Vec<Var> = order.iter().map(|&i| vars[i].clone()).collect();
        let steps_per_epoch = (data.train.len() as u64).div_ceil(config.batch_size as u64);
        let total_steps = config.steps.unwrap_or(config.epochs * steps_per_epoch);
        let opt = AdamW::new(config.adamw, &vars).ctx(|| "the optimizer".into())?;
        let ema = match config.ema {
            Some(d) => Some(Ema::new(d, &vars).ctx(|| "the EMA".into())?),
            None => None,
        };
        let ddpm = DdpmSchedule::new(&policy.diffusion).ctx(|| "the noise schedule".into())?;
        Ok(Self {
            schedule: CosineWithWarmup {
                base_lr: config.lr,
                warmup_steps: config.warmup_steps,
                total_steps,
            },
            compute: if config.bf16 { DType::BF16 } else { DType::F32 },
            config,
            policy,
            dataset,
            device: device.clone(),
            names,
            vars,
            opt,
            ema,
            ddpm,
            step: 0,
            total_steps,
            steps_per_epoch,
            history: Vec::new(),
        })
    }

    pub fn parameter_count(&self) -> usize {
        self.vars.iter().map(|v| v.elem_count()).sum()
    }

    pub fn epoch(&self) -> u64 {
        self.step / self.steps_per_epoch.max(1)
    }

    pub fn is_done(&self) -> bool {
        self.step >= self.total_steps
    }

    fn networks_from(&self, tensors: &[Tensor]) -> Result<PolicyNetworks, TrainError> {
        let map = self
            .names
            .iter()
            .cloned()
            .zip(tensors.iter().cloned())
            .collect();
        let vb = VarBuilder::from_backend(
            Box::new(TrainedVars(map)),
            self.compute,
            self.device.clone(),
        );
        Ok(PolicyNetworks::new(&self.policy, vb.clone(), vb)?)
    }

    /// The networks on the trained variables (gradients reach them). They hold copies of some
    /// weights (fused projections): build them again after every optimizer step.
    pub fn networks(&self) -> Result<PolicyNetworks, TrainError> {
        let t: Vec<Tensor> = self.vars.iter().map(|v| v.as_tensor().clone()).collect();
        self.networks_from(&t)
    }

    /// The samples of step `step`.
    pub fn batch_refs(&self, data: &TrainingSet, step: u64) -> Vec<SampleRef> {
        let spe = self.steps_per_epoch.max(1);
        let (epoch, k) = (step / spe, (step % spe) as usize);
        let order = permutation(
            data.train.len(),
            &mut rng(self.config.seed, Stream::Order, epoch),
        );
        let b = self.config.batch_size;
        order[k * b..((k + 1) * b).min(order.len())]
            .iter()
            .map(|&i| data.train[i])
            .collect()
    }

    /// One optimizer step on the next batch.
    pub fn train_step(&mut self, data: &TrainingSet) -> Result<StepStats, TrainError> {
        self.train_step_timed(data).map(|(stats, _)| stats)
    }

    /// [`Self::train_step`], with the wall time of each of its phases (the device synchronised
    /// at each phase's end, so that queued GPU work is counted where it was issued).
    pub fn train_step_timed(
        &mut self,
        data: &TrainingSet,
    ) -> Result<(StepStats, StepTimes), TrainError> {
        let device = self.device.clone();
        let sync = |what: &str| {
            device
                .synchronize()
                .ctx(|| format!("synchronising after {what}"))
        };
        let start = Instant::now();
        let step = self.step;
        let refs = self.batch_refs(data, step);
        let mut aug = rng(self.config.seed, Stream::Augment, step);
        let mut noise = rng(self.config.seed, Stream::Noise, step);
        let batch = data.batch(
            &refs,
            Some((&mut aug, self.config.color_jitter.as_ref())),
            &mut noise,
            self.policy.diffusion.num_train_timesteps,
            &self.device,
        )?;
        sync("the batch")?;
        let t_batch = Instant::now();
        let networks = self.networks()?;
        sync("the network rebuild")?;
        let t_rebuild = Instant::now();
        let loss = policy_loss(&networks, &self.ddpm, &batch)?;
        let loss_value = loss
            .to_dtype(DType::F64)
            .and_then(|l| l.to_scalar::<f64>())
            .ctx(|| "reading the loss".into())?;
        if !loss_value.is_finite() {
            return Err(TrainError::NonFinite {
                step,
                loss: loss_value,
            });
        }
        let t_forward = Instant::now();
        let mut grads = loss.backward().ctx(|| "the backward pass".into())?;
        drop(networks);
        sync("the backward pass")?;
        let t_backward = Instant::now();
        let grad_norm = match self.config.grad_clip_norm {
            Some(max) => clip_grad_norm(&self.vars, &mut grads, max),
            None => clip_grad_norm(&self.vars, &mut grads, f64::INFINITY),
        }
        .ctx(|| "clipping the gradients".into())?;
        let lr = self.schedule.lr(step);
        self.opt
            .step(&self.vars, &grads, lr)
            .ctx(|| "the AdamW step".into())?;
        if let Some(ema) = &mut self.ema {
            ema.update(&self.vars).ctx(|| "the EMA update".into())?;
        }
        sync("the update")?;
        let t_update = Instant::now();
        let epoch = self.epoch();
        self.step += 1;
        let stats = StepStats {
            step: self.step,
            epoch,
            loss: loss_value,
            lr,
            grad_norm,
        };
        let times = StepTimes {
            batch: t_batch - start,
            rebuild: t_rebuild - t_batch,
            forward: t_forward - t_rebuild,
            backward: t_backward - t_forward,
            update: t_update - t_backward,
        };
        Ok((stats, times))
    }

    /// The weights the checkpoint ships: the EMA when the run keeps one.
    fn shipped(&self) -> Vec<Tensor> {
        match &self.ema {
            Some(e) => e.shadow.clone(),
            None => self.vars.iter().map(|v| v.as_tensor().detach()).collect(),
        }
    }

    /// The mean loss of the shipped weights over the held-out samples (the first
    /// `val_samples` of a fixed shuffle), centre-cropped, without jitter, with noise and
    /// timesteps fixed by the seed: the same numbers at every validation. `None` without
    /// held-out episodes.
    pub fn validation_loss(&self, data: &TrainingSet) -> Result<Option<f64>, TrainError> {
        if data.val.is_empty() || self.config.val_samples == 0 {
            return Ok(None);
        }
        let order = permutation(
            data.val.len(),
            &mut rng(self.config.seed, Stream::Validation, 0),
        );
        let refs: Vec<SampleRef> = order
            .iter()
            .take(self.config.val_samples)
            .map(|&i| data.val[i])
            .collect();
        let networks = self.networks_from(&self.shipped())?;
        let (mut sum, mut n) = (0f64, 0usize);
        for (i, chunk) in refs.chunks(self.config.batch_size).enumerate() {
            let mut noise = rng(self.config.seed, Stream::Validation, 1 + i as u64);
            let batch = data.batch(
                chunk,
                None,
                &mut noise,
                self.policy.diffusion.num_train_timesteps,
                &self.device,
            )?;
            let loss = policy_loss(&networks, &self.ddpm, &batch)?
                .detach()
                .to_dtype(DType::F64)
                .and_then(|l| l.to_scalar::<f64>())
                .ctx(|| "the validation loss".into())?;
            sum += loss * chunk.len() as f64;
            n += chunk.len();
        }
        Ok(Some(sum / n as f64))
    }

    /// Writes the checkpoint folder `dir` (see the module docs); a folder that exists is
    /// replaced only once the new one is complete.
    pub fn save(&self, dir: &Path, data: &TrainingSet) -> Result<(), TrainError> {
        let file_err = |path: &Path, e: std::io::Error| TrainError::File {
            path: path.to_path_buf(),
            message: e.to_string(),
        };
        let partial = dir.with_extension("partial");
        if partial.exists() {
            std::fs::remove_dir_all(&partial).map_err(|e| file_err(&partial, e))?;
        }
        let shipped: HashMap<String, Tensor> =
            self.names.iter().cloned().zip(self.shipped()).collect();
        policy_model::checkpoint::write(&partial, &self.policy, &shipped, &data.normalization())?;
        let mut tensors = HashMap::new();
        for (i, (name, var)) in self.names.iter().zip(&self.vars).enumerate() {
            tensors.insert(format!("param.{name}"), var.as_tensor().detach());
            tensors.insert(format!("m.{name}"), self.opt.first_moment[i].clone());
            tensors.insert(format!("v.{name}"), self.opt.second_moment[i].clone());
            if let Some(e) = &self.ema {
                tensors.insert(format!("ema.{name}"), e.shadow[i].clone());
            }
        }
        let tensors_path = partial.join(STATE_TENSORS);
        candle_core::safetensors::save(&tensors, &tensors_path).map_err(|e| TrainError::File {
            path: tensors_path.clone(),
            message: e.to_string(),
        })?;
        let state = SavedState {
            step: self.step,
            total_steps: self.total_steps,
            steps_per_epoch: self.steps_per_epoch,
            config: self.config.clone(),
            policy: self.policy.clone(),
            dataset: self.dataset.clone(),
            ema_updates: self.ema.as_ref().map_or(0, |e| e.updates),
            history: self.history.clone(),
        };
        let state_path = partial.join(STATE_FILE);
        // Plain structs of numbers and strings always serialise.
        let text = serde_json::to_string_pretty(&state).expect("training state serialises");
        std::fs::write(&state_path, text + "\n").map_err(|e| file_err(&state_path, e))?;
        if dir.exists() {
            std::fs::remove_dir_all(dir).map_err(|e| file_err(dir, e))?;
        }
        std::fs::rename(&partial, dir).map_err(|e| file_err(dir, e))?;
        Ok(())
    }

    /// The run saved in the checkpoint folder `dir`, continuing at its step. `data` must be the
    /// dataset it trained on (the same episodes and split).
    pub fn resume(
        dir: &Path,
        data: &TrainingSet,
        source: &str,
        device: &Device,
    ) -> Result<Self, TrainError> {
        let err = |message: String| TrainError::Resume {
            path: dir.to_path_buf(),
            message,
        };
        let state_path = dir.join(STATE_FILE);
        let text = std::fs::read_to_string(&state_path)
            .map_err(|e| err(format!("{}: {e}", state_path.display())))?;
        let state: SavedState = serde_json::from_str(&text)
            .map_err(|e| err(format!("{}: {e}", state_path.display())))?;
        let now = DatasetInfo::of(source, data);
        if (
            now.episodes,
            now.frames,
            &now.train_episodes,
            &now.val_episodes,
        ) != (
            state.dataset.episodes,
            state.dataset.frames,
            &state.dataset.train_episodes,
            &state.dataset.val_episodes,
        ) {
            return Err(err(format!(
                "the dataset differs from the one trained on ({} episodes / {} frames, train {:?}, held out {:?}; now {} / {}, {:?}, {:?})",
                state.dataset.episodes,
                state.dataset.frames,
                state.dataset.train_episodes,
                state.dataset.val_episodes,
                now.episodes,
                now.frames,
                now.train_episodes,
                now.val_episodes
            )));
        }
        let tensors_path = dir.join(STATE_TENSORS);
        let saved = candle_core::safetensors::load(&tensors_path, device)
            .map_err(|e| err(format!("{}: {e}", tensors_path.display())))?;
        let get = |k: String| -> Result<Tensor, TrainError> {
            saved
                .get(&k)
                .cloned()
                .ok_or_else(|| err(format!("{} has no `{k}`", tensors_path.display())))
        };
        let names: Vec<String> = policy_model::checkpoint::vision_tensors(&state.policy)
            .into_iter()
            .chain(policy_model::checkpoint::head_tensors(&state.policy))
            .map(|(n, _)| n)
            .collect();
        let mut weights = HashMap::new();
        for n in &names {
            weights.insert(n.clone(), get(format!("param.{n}"))?);
        }
        let mut t = Self::new(
            state.config.clone(),
            state.policy.clone(),
            weights,
            data,
            state.dataset.clone(),
            device,
        )?;
        if (t.steps_per_epoch, t.total_steps) != (state.steps_per_epoch, state.total_steps) {
            return Err(err(format!(
                "{} batches an epoch and {} steps now, {} and {} when saved",
                t.steps_per_epoch, t.total_steps, state.steps_per_epoch, state.total_steps
            )));
        }
        for (i, n) in t.names.clone().iter().enumerate() {
            t.opt.first_moment[i] = get(format!("m.{n}"))?;
            t.opt.second_moment[i] = get(format!("v.{n}"))?;
            if let Some(e) = &mut t.ema {
                e.shadow[i] = get(format!("ema.{n}"))?;
            }
        }
        t.opt.step = state.step;
        if let Some(e) = &mut t.ema {
            e.updates = state.ema_updates;
        }
        t.step = state.step;
        t.history = state.history;
        Ok(t)
    }
}
