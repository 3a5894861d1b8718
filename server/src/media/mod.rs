//! The operator's video: H264 encoding set up for teleoperation, each track on its own thread.

mod h264_encoder;
mod video_stream;

pub use h264_encoder::{EncodeError, EncodedFrame, EncoderSettings, H264Encoder};
pub use video_stream::{FrameSink, VideoStats, VideoStream};
