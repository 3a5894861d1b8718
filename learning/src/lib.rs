//! `momart-learning`: imitation learning from recorded episodes.
//!
//! - [`data`]: a dataset folder decoded once into a cache file that training reads sequences
//!   from with one read per key, memory bounded whatever the dataset's size.
//! - [`model`]: the networks in candle: encoders, BC, BC-RNN and BC-TieredRNN with a GMM head.
//! - [`train`]: the training loop with its config presets, checkpoints, metrics log and plots.
//! - [`eval`]: rollouts of a policy in the simulator.

pub mod data;
pub mod eval;
pub mod model;
pub mod train;
