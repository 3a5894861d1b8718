//! The networks, in candle: encoders per observation key, the recurrent cores, the GMM action
//! head and the binary entries' Bernoulli heads, the policies built from them, and the cVAE error detector.

mod action_distribution;
mod conv;
mod cpu_buffers;
mod cvae;
mod detector_state;
mod gmm;
mod image_encoder;
mod latent_mixture;
mod lstm_sequence;
mod mlp;
mod observation_encoder;
mod observation_tensors;
mod parameters;
mod policy;
mod recurrent;
mod resnet18;
mod scan_encoder;
mod spatial_softmax;
mod tiered_rnn;
mod winograd_conv;

pub use action_distribution::{ActionDistribution, BINARY_ENTRIES, BinaryActions, DEFAULT_BINARY_CUTOFF, truncated};
pub use conv::{ChannelOrder, Conv, ConvGeometry};
pub(crate) use cpu_buffers::{contiguous, contiguous_mut};
pub use cvae::{Cvae, CvaeLoss, DetectorConfig, DetectorNetworkConfig, DetectorSignals};
pub use detector_state::{DetectorStateConfig, StateImage, detector_states};
pub use gmm::{Gmm, GmmConfig, GmmHead, softplus};
pub use image_encoder::{ImageEncoder, ImageEncoderConfig, ImageTrunk};
pub use latent_mixture::{DiagonalGaussian, GaussianMixture, LOGVAR_RANGE, kl_estimate};
pub use mlp::Mlp;
pub use observation_encoder::{InputKind, ObservationEncoder, ObservationEncoderConfig, ObservationInput};
pub use observation_tensors::{Crop, MIN_STD, observation_tensors};
pub use parameters::Parameters;
pub use policy::{CoreConfig, Policy, PolicyConfig, PolicyState};
pub use recurrent::{LstmStates, StackedLstm};
pub use resnet18::{RESNET18_CHANNELS, ResNet18};
pub use scan_encoder::ScanEncoder;
pub use spatial_softmax::{spatial_softmax, spatial_softmax_as_tensor_ops};
pub use tiered_rnn::{TierConfig, TieredRnn, TieredRnnConfig, TieredState};
