//! lerobot's names and layout against ours (DESIGN 7), for fixtures made from lerobot's modules:
//! the library's mapping (`policy_model::lerobot`), which the checkpoint importer uses.

#[allow(unused_imports)]
pub use policy_model::lerobot::{CondLayout, unet_name};
