//! An episode's observations as named arrays, with robomimic's MoMaRT key names: what the
//! robomimic export writes and what training reads.

use std::ops::Range;

use super::DEPTH_RANGE_M;
use crate::Env;
use crate::episode::{EpisodeData, LowDimRecord};
use crate::observation::Observation;
use crate::render::RgbdFrame;

/// The element type of a key.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KeyType {
    /// Bytes (RGB images).
    U8,
    /// 32-bit floats.
    F32,
}

impl KeyType {
    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            KeyType::U8 => 1,
            KeyType::F32 => 4,
        }
    }
}

/// The values of one key over a range of steps.
#[derive(Clone, Debug, PartialEq)]
pub enum KeyValues {
    /// For [`KeyType::U8`].
    U8(Vec<u8>),
    /// For [`KeyType::F32`].
    F32(Vec<f32>),
}

/// One key over a range of steps: `steps x shape` values.
#[derive(Clone, Debug, PartialEq)]
pub struct KeyArray {
    /// `rgb`, `depth_wrist`, `proprio`, ...
    pub name: &'static str,
    /// The shape of one step's value (`[h, w, 3]` for RGB, `[10]` for proprio).
    pub shape: Vec<usize>,
    /// Its values.
    pub values: KeyValues,
}

/// The keys of camera images: those [`crate::episode::read_episode_without_cameras`] leaves out.
pub const CAMERA_KEYS: [&str; 4] = ["rgb", "rgb_wrist", "depth", "depth_wrist"];

/// The observation keys an episode holds, in this order: `rgb`, `rgb_wrist` (u8 `h x w x 3`),
/// `depth`, `depth_wrist` (f32 `h x w x 1`, metres / [`DEPTH_RANGE_M`] clipped to [0, 1]), `scan`
/// (f32 rays), `proprio` (10), `proprio_nav` (2), `gt_nav` (4), `object` (7), `object_in_base` (9,
/// derived from `object` and `gt_nav`: no recording stores it), `articulations` (5, see
/// [`crate::episode::ARTICULATED_PARTS`]), `arm_target` (9, see
/// [`crate::episode::LowDimRecord::arm_target`]), `gripper` (2, see
/// [`crate::episode::LowDimRecord::gripper`]), `trash` (3, see
/// [`crate::episode::LowDimRecord::trash`]), `trash_in_base` (3, derived), `trash_can` (3, see
/// [`crate::episode::LowDimRecord::trash_can`]), `trash_can_in_base` (4, derived). Camera, scan,
/// articulation, arm target, gripper and trash keys are left out when the episode has none (the
/// recorded low-dimensional ones: absent from episodes recorded before the keys existed).
/// `steps` indexes observations; `actions` over `steps` needs
/// `steps.end <= episode.steps()`.
pub fn observation_arrays(e: &EpisodeData, steps: Range<usize>) -> Vec<KeyArray> {
    fn window<'a, T>(all: &'a [T], steps: &Range<usize>) -> &'a [T] {
        if all.is_empty() { all } else { &all[steps.clone()] }
    }
    arrays(window(&e.head, &steps), window(&e.wrist, &steps), window(&e.scans, &steps), &e.lowdim[steps])
}

/// The same keys for one live step: what a policy rolled out in the [`Env`] sees, exactly as
/// training saw the recorded step. Camera and scan keys are left out when the observation has
/// none.
pub fn live_observation_arrays(env: &Env, observation: &Observation) -> Vec<KeyArray> {
    let lowdim = LowDimRecord::with_proprio(env, observation.proprio);
    let frame = |f: &RgbdFrame| if f.rgb.is_empty() { Vec::new() } else { vec![f.clone()] };
    let scans = if observation.scan.is_empty() { Vec::new() } else { vec![observation.scan.clone()] };
    arrays(&frame(&observation.head), &frame(&observation.wrist), &scans, &[lowdim])
}

/// The keys of a run of steps, one element per step in each slice (or empty slices for absent
/// sensors).
fn arrays(head: &[RgbdFrame], wrist: &[RgbdFrame], scans: &[Vec<f32>], lowdim: &[LowDimRecord]) -> Vec<KeyArray> {
    let mut keys = Vec::new();
    for (name, frames) in [("rgb", head), ("rgb_wrist", wrist)] {
        if let Some(first) = frames.first() {
            let rgb = frames.iter().flat_map(|f| f.rgb.iter().copied()).collect();
            let shape = vec![first.height as usize, first.width as usize, 3];
            keys.push(KeyArray { name, shape, values: KeyValues::U8(rgb) });
        }
    }
    for (name, frames) in [("depth", head), ("depth_wrist", wrist)] {
        if let Some(first) = frames.first() {
            let depth =
                frames.iter().flat_map(|f| f.depth.iter().map(|d| (d / DEPTH_RANGE_M).clamp(0.0, 1.0))).collect();
            let shape = vec![first.height as usize, first.width as usize, 1];
            keys.push(KeyArray { name, shape, values: KeyValues::F32(depth) });
        }
    }
    if let Some(first) = scans.first() {
        let scan = scans.iter().flatten().copied().collect();
        keys.push(KeyArray { name: "scan", shape: vec![first.len()], values: KeyValues::F32(scan) });
    }
    let lowdim_keys: [LowDimKey; 5] = [
        ("proprio", 10, |o| o.proprio.proprio_vector().to_vec()),
        ("proprio_nav", 2, |o| o.proprio.base_velocity.to_vec()),
        ("gt_nav", 4, |o| o.gt_nav().to_vec()),
        ("object", 7, |o| o.object.to_vec()),
        ("object_in_base", 9, |o| o.object_in_base().to_vec()),
    ];
    for (name, dim, value) in lowdim_keys {
        let values = lowdim.iter().flat_map(value).collect();
        keys.push(KeyArray { name, shape: vec![dim], values: KeyValues::F32(values) });
    }
    keys.extend(recorded_key("articulations", lowdim, |o| o.articulations));
    keys.extend(recorded_key("arm_target", lowdim, |o| o.arm_target));
    keys.extend(recorded_key("gripper", lowdim, |o| o.gripper));
    keys.extend(recorded_key("trash", lowdim, |o| o.trash));
    keys.extend(recorded_key("trash_in_base", lowdim, LowDimRecord::trash_in_base));
    keys.extend(recorded_key("trash_can", lowdim, |o| o.trash_can));
    keys.extend(recorded_key("trash_can_in_base", lowdim, LowDimRecord::trash_can_in_base));
    keys
}

/// A key that only records made after it was added hold: `None` unless every step has it.
fn recorded_key<const N: usize>(
    name: &'static str,
    lowdim: &[LowDimRecord],
    value: impl Fn(&LowDimRecord) -> Option<[f32; N]>,
) -> Option<KeyArray> {
    let steps: Vec<[f32; N]> = lowdim.iter().map(value).collect::<Option<_>>().filter(|s: &Vec<_>| !s.is_empty())?;
    Some(KeyArray { name, shape: vec![N], values: KeyValues::F32(steps.into_iter().flatten().collect()) })
}

/// A low-dimensional key: its name, width, and how to read it off a record.
type LowDimKey = (&'static str, usize, fn(&LowDimRecord) -> Vec<f32>);

/// The actions to learn from at `steps` (`steps x 10`): each step's
/// [`crate::episode::ActionRecord::label`], the demonstrator's intended action where execution
/// noise perturbed it, else the applied one.
pub fn action_array(e: &EpisodeData, steps: Range<usize>) -> KeyArray {
    KeyArray { name: "actions", shape: vec![crate::ACTION_DIM], values: KeyValues::F32(action_labels(e, steps)) }
}

/// Whether each of `steps` is taught (`steps x 1`: 1, or 0 for a step of a mistake a
/// demonstrator showed on purpose, [`crate::episode::ActionRecord::is_taught`]): a learner
/// weights each step's loss by it.
pub fn taught_array(e: &EpisodeData, steps: Range<usize>) -> KeyArray {
    let taught = e.actions[steps].iter().map(|a| if a.is_taught() { 1.0 } else { 0.0 }).collect();
    KeyArray { name: "taught", shape: vec![1], values: KeyValues::F32(taught) }
}

/// [`action_array`]'s values.
pub(crate) fn action_labels(e: &EpisodeData, steps: Range<usize>) -> Vec<f32> {
    e.actions[steps].iter().flat_map(|a| a.label()).collect()
}
