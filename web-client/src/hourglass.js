// The hourglass joystick of the paper's appendix A, as the page draws and reads it. The server
// maps the position to base velocities (server/src/teleop/joystick.rs); the page only turns a
// touch into a position in the unit disk and names the zone under the finger, with the same
// constants, so the drawing matches what the robot does.

/** Radius of the dead zone: no motion. */
export const DEAD_ZONE = 0.15;
/** Half height of the horizontal band: turn in place. */
export const TURN_BAND = 0.2;

/**
 * A touch at (px, py) on a joystick centred at (cx, cy) with radius r, in screen pixels (y down),
 * as a position in the unit disk (x right, y up), clamped to the rim.
 */
export function touchToStick(px, py, cx, cy, r) {
  let x = (px - cx) / r;
  let y = (cy - py) / r;
  const len = Math.hypot(x, y);
  if (len > 1) {
    x /= len;
    y /= len;
  }
  return [x, y];
}

/** Which zone of the hourglass a stick position is in: 'dead', 'turn' or 'drive'. */
export function zoneOf([x, y]) {
  if (Math.hypot(x, y) < DEAD_ZONE) return 'dead';
  if (Math.abs(y) <= TURN_BAND) return 'turn';
  return 'drive';
}

/**
 * The outline of the hourglass drive region, as points of the unit disk (for drawing): above and
 * below the turning band, widening toward the rim.
 */
export function hourglassOutline(steps = 24) {
  const top = [];
  for (let i = 0; i <= steps; i++) {
    const a = Math.asin(TURN_BAND) + (i / steps) * (Math.PI - 2 * Math.asin(TURN_BAND));
    top.push([Math.cos(a), Math.sin(a)]);
  }
  return { top, bottom: top.map(([x, y]) => [x, -y]) };
}
