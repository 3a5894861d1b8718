//! The networks, in candle: the GMM action head and the recurrent core (the observation
//! encoders, BC, BC-RNN and BC-TieredRNN follow).

mod gmm;
mod recurrent;

pub use gmm::{Gmm, GmmConfig, GmmHead, softplus};
pub use recurrent::{LstmStates, StackedLstm};
