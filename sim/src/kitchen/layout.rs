//! The two kitchen layouts: which wall slot each of the dishwasher, dresser and sink stands in.

use std::f32::consts::{FRAC_PI_2, PI};
use std::fmt;
use std::str::FromStr;

use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use super::Furniture;
use crate::error::SimError;

/// A place against a wall: the middle of the furniture's back on the wall, and the direction its
/// front faces.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Slot {
    /// Floor point (x, y) on the wall behind the furniture.
    pub back: [f32; 2],
    /// Yaw of the furniture's front normal (rad).
    pub yaw: f32,
}

impl Slot {
    /// The frame of a piece of furniture of `depth` standing in the slot (see
    /// [`super::furniture`]).
    pub fn frame(&self, depth: f32) -> Pose {
        let facing = Vector::new(self.yaw.cos(), self.yaw.sin(), 0.0);
        Pose::from_parts(
            Vector::new(self.back[0], self.back[1], 0.0) + facing * depth,
            Rotation::from_rotation_z(self.yaw),
        )
    }
}

/// The three wall slots that the dishwasher, dresser and sink share.
pub const SLOTS: [Slot; 3] = [
    Slot { back: [-1.6, 2.5], yaw: -FRAC_PI_2 },
    Slot { back: [0.9, 2.5], yaw: -FRAC_PI_2 },
    Slot { back: [3.0, -0.5], yaw: PI },
];

/// Which kitchen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Layout {
    /// The kitchen of the main datasets.
    #[default]
    Standard,
    /// The few-shot generalisation kitchen: the dishwasher, dresser and sink have swapped places.
    Shifted,
}

impl Layout {
    /// Every layout.
    pub const ALL: [Layout; 2] = [Layout::Standard, Layout::Shifted];

    /// Its name.
    pub fn name(self) -> &'static str {
        match self {
            Layout::Standard => "standard",
            Layout::Shifted => "shifted",
        }
    }

    /// The slot a piece of furniture stands in.
    pub fn slot_of(self, furniture: Furniture) -> Slot {
        let index = match (self, furniture) {
            (Layout::Standard, Furniture::Dishwasher) => 0,
            (Layout::Standard, Furniture::Dresser) => 1,
            (Layout::Standard, Furniture::Sink) => 2,
            (Layout::Shifted, Furniture::Sink) => 0,
            (Layout::Shifted, Furniture::Dishwasher) => 1,
            (Layout::Shifted, Furniture::Dresser) => 2,
        };
        SLOTS[index]
    }
}

impl fmt::Display for Layout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Layout {
    type Err = SimError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Layout::ALL.into_iter().find(|l| l.name() == s).ok_or_else(|| SimError::UnknownLayout {
            name: s.to_owned(),
            known: Layout::ALL.map(Layout::name).join(", "),
        })
    }
}
