//! H264 for a browser: openh264 set up for teleoperation rather than its defaults (120 kbps,
//! frame skipping, no periodic keyframe).

use openh264::OpenH264API;
use openh264::encoder::{
    BitRate, Complexity, Encoder, EncoderConfig, FrameRate, IntraFramePeriod, Level, Profile, RateControlMode,
    UsageType,
};
use openh264::formats::{RgbSliceU8, YUVBuffer};

/// How a video track is encoded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EncoderSettings {
    /// Frame width (even).
    pub width: u32,
    /// Frame height (even).
    pub height: u32,
    /// Frames per second the encoder plans its rate for.
    pub fps: f32,
    /// Target bit rate.
    pub bits_per_second: u32,
    /// A keyframe (IDR) every this many frames, so a receiver that lost packets recovers by
    /// itself; PLI/FIR requests force one sooner.
    pub keyframe_interval: u32,
}

impl EncoderSettings {
    /// The settings for a view of `width` x `height` at 20 fps: about 0.1 bit per pixel per frame,
    /// a keyframe every 2 s.
    pub fn for_view(width: u32, height: u32) -> Self {
        let bits = (f64::from(width * height) * 20.0 * 0.1) as u32;
        Self { width, height, fps: 20.0, bits_per_second: bits.clamp(200_000, 4_000_000), keyframe_interval: 40 }
    }
}

/// What can go wrong encoding.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// openh264 refused the settings or a frame.
    #[error("the H264 encoder failed: {0}")]
    Codec(#[from] openh264::Error),
    /// The encoder thread could not be started.
    #[error("cannot start an encoder thread: {0}")]
    Thread(std::io::Error),
    /// The frame is not `width x height x 3` bytes, or the size is odd.
    #[error("a {width}x{height} RGB frame has {expected} bytes, not {got} (and both sides must be even)")]
    FrameSize {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// `width * height * 3`.
        expected: usize,
        /// What was given.
        got: usize,
    },
}

/// One encoded access unit (Annex B: start codes before every NAL unit).
#[derive(Clone, Debug)]
pub struct EncodedFrame {
    /// The NAL units, SPS and PPS first on a keyframe.
    pub data: Vec<u8>,
    /// Whether it is an IDR frame (a receiver can start here).
    pub keyframe: bool,
}

/// An H264 encoder: Constrained Baseline (what every browser decodes, and what
/// `packetization-mode=1` with profile `42e01f` names), real-time camera mode, no frame skipping,
/// a periodic IDR and an IDR on request.
pub struct H264Encoder {
    encoder: Encoder,
    settings: EncoderSettings,
    frames: u64,
}

impl H264Encoder {
    /// An encoder for `settings`.
    pub fn new(settings: EncoderSettings) -> Result<Self, EncodeError> {
        let config = EncoderConfig::new()
            .usage_type(UsageType::CameraVideoRealTime)
            .profile(Profile::Baseline)
            .level(Level::Level_3_1)
            .rate_control_mode(RateControlMode::Bitrate)
            .bitrate(BitRate::from_bps(settings.bits_per_second))
            .max_frame_rate(FrameRate::from_hz(settings.fps))
            // A skipped frame is latency the operator sees as a freeze.
            .skip_frames(false)
            .complexity(Complexity::Low)
            .intra_frame_period(IntraFramePeriod::from_num_frames(settings.keyframe_interval))
            // Single-threaded: the session threads already use every core.
            .num_threads(1);
        let encoder = Encoder::with_api_config(OpenH264API::from_source(), config)?;
        Ok(Self { encoder, settings, frames: 0 })
    }

    /// Makes the next frame an IDR (a receiver asked: PLI or FIR).
    pub fn request_keyframe(&mut self) {
        self.encoder.force_intra_frame();
    }

    /// Encodes one RGB frame (`width x height x 3` bytes, row-major).
    pub fn encode(&mut self, rgb: &[u8]) -> Result<EncodedFrame, EncodeError> {
        let EncoderSettings { width, height, .. } = self.settings;
        let expected = (width * height * 3) as usize;
        if rgb.len() != expected || width % 2 == 1 || height % 2 == 1 {
            return Err(EncodeError::FrameSize { width, height, expected, got: rgb.len() });
        }
        let yuv = YUVBuffer::from_rgb_source(RgbSliceU8::new(rgb, (width as usize, height as usize)));
        let timestamp =
            openh264::Timestamp::from_millis((self.frames as f64 * 1000.0 / f64::from(self.settings.fps)) as u64);
        self.frames += 1;
        let stream = self.encoder.encode_at(&yuv, timestamp)?;
        let keyframe = matches!(stream.frame_type(), openh264::encoder::FrameType::IDR);
        Ok(EncodedFrame { data: stream.to_vec(), keyframe })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient(width: u32, height: u32, shift: u32) -> Vec<u8> {
        (0..height)
            .flat_map(|y| (0..width).flat_map(move |x| [((x + shift) % 256) as u8, (y % 256) as u8, 128]))
            .collect()
    }

    #[test]
    fn first_frame_is_a_keyframe_with_parameter_sets_and_the_period_holds() {
        let mut settings = EncoderSettings::for_view(160, 120);
        settings.keyframe_interval = 5;
        let mut encoder = H264Encoder::new(settings).expect("encoder");
        let mut keyframes = Vec::new();
        for i in 0..11 {
            let frame = encoder.encode(&gradient(160, 120, i)).expect("encode");
            assert!(!frame.data.is_empty(), "frame {i} was skipped");
            if frame.keyframe {
                keyframes.push(i);
            }
            if i == 0 {
                let types: Vec<u8> = openh264::nal_units(&frame.data)
                    .map(|n| n[n.iter().position(|&b| b == 1).unwrap_or(0) + 1] & 0x1f)
                    .collect();
                assert!(
                    types.contains(&7) && types.contains(&8) && types.contains(&5),
                    "first frame NAL types {types:?}"
                );
            }
        }
        assert_eq!(keyframes, vec![0, 5, 10]);
    }

    #[test]
    fn a_keyframe_request_is_honoured_on_the_next_frame() {
        let mut encoder = H264Encoder::new(EncoderSettings::for_view(160, 120)).expect("encoder");
        for i in 0..3 {
            encoder.encode(&gradient(160, 120, i)).expect("encode");
        }
        encoder.request_keyframe();
        assert!(encoder.encode(&gradient(160, 120, 3)).expect("encode").keyframe);
        assert!(!encoder.encode(&gradient(160, 120, 4)).expect("encode").keyframe);
    }

    #[test]
    fn a_frame_of_the_wrong_size_is_refused() {
        let mut encoder = H264Encoder::new(EncoderSettings::for_view(160, 120)).expect("encoder");
        let e = encoder.encode(&[0; 100]).expect_err("wrong size");
        assert!(e.to_string().contains("160x120"), "{e}");
    }
}
