//! Names of the kitchen's objects, articulations, regions, handles and landmarks: what tasks,
//! experts and recorded stage events refer to them by.

/// The room's floor (see [`crate::SceneBuilder::room`]).
pub const FLOOR: &str = "floor";
/// The table.
pub const TABLE: &str = "table";
/// The region just above the table top.
pub const TABLE_TOP: &str = "table_top";
/// The dresser.
pub const DRESSER: &str = "dresser";
/// The region just above the dresser's top.
pub const DRESSER_TOP: &str = "dresser_top";
/// The dresser's top drawer.
pub const DRAWER_TOP: &str = "dresser_drawer_top";
/// The dresser's middle drawer.
pub const DRAWER_MIDDLE: &str = "dresser_drawer_middle";
/// The dresser's bottom drawer.
pub const DRAWER_BOTTOM: &str = "dresser_drawer_bottom";
/// The dishwasher.
pub const DISHWASHER: &str = "dishwasher";
/// The region just above the dishwasher's top.
pub const DISHWASHER_TOP: &str = "dishwasher_top";
/// The dishwasher's door.
pub const DISHWASHER_DOOR: &str = "dishwasher_door";
/// The dishwasher's tray.
pub const DISHWASHER_TRAY: &str = "dishwasher_tray";
/// The sink counter.
pub const SINK: &str = "sink";
/// The sink's basin.
pub const SINK_BASIN: &str = "sink_basin";
/// The trash can.
pub const TRASH_CAN: &str = "trash_can";
/// The inside of the trash can.
pub const TRASH_CAN_INSIDE: &str = "trash_can_inside";
/// The bowl.
pub const BOWL: &str = "bowl";
/// The piece of trash in the bowl.
pub const TRASH: &str = "trash";

/// The name of an articulated part's handle.
pub fn handle_of(part: &str) -> String {
    format!("{part}_handle")
}

/// The name of the region inside a drawer or tray.
pub fn inside_of(part: &str) -> String {
    format!("{part}_inside")
}
