//! The mimic-one recipe on the simulated station (paper, "Data collection" and "Evaluation"):
//!
//! - [`expert`]: the scripted expert operator, planned from the episode's scene (bread), and
//!   [`battery`] its battery insertion;
//! - [`rig`]: a plan played straight into the sim in this process (a quick check of an expert);
//! - [`episode`]: one episode through the live station under the orchestrator: the expert's
//!   stream through teleop's scripted source, the recorder recording, the sim's judgement read
//!   at the end and given as the collector's label;
//! - [`runs`]: the stages (expert episodes, evaluation, curation), each resumable;
//! - [`stats`]: success rates with their 95 % interval, failure modes tallied;
//! - [`timing`]: the wall time of a run's stages, a stopped invocation's included.

pub mod battery;
pub mod bottles;
pub mod episode;
pub mod expert;
pub mod rig;
pub mod runs;
pub mod stats;
pub mod timing;
