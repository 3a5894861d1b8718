//! `momart-learning`: imitation learning from recorded episodes (issue 7 onward).
//!
//! - [`data`]: a dataset folder decoded once into a cache file that training reads sequences
//!   from with one read per key, memory bounded whatever the dataset's size.
//! - [`model`]: the networks in candle (the GMM action head, the LSTM core so far).

pub mod data;
pub mod model;
