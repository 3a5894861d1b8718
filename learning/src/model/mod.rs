//! The networks, in candle: the GMM action head, the recurrent core and the image encoder (the
//! scan encoder, BC, BC-RNN and BC-TieredRNN follow).

mod gmm;
mod image_encoder;
mod recurrent;

pub use gmm::{Gmm, GmmConfig, GmmHead, softplus};
pub use image_encoder::{ImageEncoder, ImageEncoderConfig, spatial_softmax};
pub use recurrent::{LstmStates, StackedLstm};
