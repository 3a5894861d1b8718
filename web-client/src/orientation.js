// Phone orientation to the quaternion the server expects: in the browser's tracking space
// (x right, y up, z toward the operator), the convention WebXR's `local` space uses. Only the
// changes while the clutch is held move the arm, so the frame only has to be level and face the
// operator's way: it is fixed at the heading the phone had when the clutch was pressed.

const DEG = Math.PI / 180;

/** Quaternion (x, y, z, w) product a * b. */
export function multiply([ax, ay, az, aw], [bx, by, bz, bw]) {
  return [
    aw * bx + ax * bw + ay * bz - az * by,
    aw * by - ax * bz + ay * bw + az * bx,
    aw * bz + ax * by - ay * bx + az * bw,
    aw * bw - ax * bx - ay * by - az * bz,
  ];
}

/** Rotation of `angle` radians about a unit axis. */
export function axisAngle([x, y, z], angle) {
  const s = Math.sin(angle / 2);
  return [x * s, y * s, z * s, Math.cos(angle / 2)];
}

/** Rotates a vector by a unit quaternion. */
export function rotate(q, [x, y, z]) {
  const [, , , w] = q;
  const conj = [-q[0], -q[1], -q[2], w];
  const [rx, ry, rz] = multiply(multiply(q, [x, y, z, 0]), conj);
  return [rx, ry, rz];
}

/** Normalised, with w >= 0 (the server checks the norm). */
export function normalize(q) {
  const n = Math.hypot(...q) || 1;
  const s = q[3] < 0 ? -1 / n : 1 / n;
  return q.map((c) => c * s);
}

/**
 * DeviceOrientation's alpha, beta, gamma (degrees; intrinsic Z-X'-Y'') as the device's
 * orientation in the Earth frame (x east, y north, z up).
 */
export function deviceToEarth(alpha, beta, gamma) {
  const z = axisAngle([0, 0, 1], (alpha || 0) * DEG);
  const x = axisAngle([1, 0, 0], (beta || 0) * DEG);
  const y = axisAngle([0, 1, 0], (gamma || 0) * DEG);
  return multiply(multiply(z, x), y);
}

/** Turns the device frame into the screen's frame when the screen is rotated (landscape). */
export function screenCompensated(qDevice, screenAngleDeg) {
  return multiply(qDevice, axisAngle([0, 0, 1], -(screenAngleDeg || 0) * DEG));
}

/**
 * The tracking frame for an operator facing `heading` (the alpha, in degrees, of a phone held
 * upright toward them): y up, z toward the operator.
 */
export function earthToTracking(headingDeg) {
  return multiply(axisAngle([1, 0, 0], -90 * DEG), axisAngle([0, 0, 1], -(headingDeg || 0) * DEG));
}

/** The orientation to send: the screen's orientation in the tracking frame. */
export function trackingOrientation(alpha, beta, gamma, screenAngleDeg, headingDeg) {
  const screen = screenCompensated(deviceToEarth(alpha, beta, gamma), screenAngleDeg);
  return normalize(multiply(earthToTracking(headingDeg), screen));
}

/** The heading the operator faces, from the screen's current orientation (degrees). */
export function headingOf(alpha, beta, gamma, screenAngleDeg) {
  const q = screenCompensated(deviceToEarth(alpha, beta, gamma), screenAngleDeg);
  // Where the screen's normal (toward the operator) points, flattened.
  const [x, y] = rotate(q, [0, 0, 1]);
  if (Math.hypot(x, y) < 1e-6) return alpha || 0;
  // The operator looks opposite to the screen normal; alpha 0 faces north (+y).
  return Math.atan2(x, -y) / DEG;
}

/**
 * A WebXR viewer pose (`XRRigidTransform` in a `local` reference space, whose axes already are
 * the tracking space) as a control message's `phone`.
 */
export function xrPoseSample(transform, emulatedPosition) {
  const p = transform.position;
  const o = transform.orientation;
  return {
    position: [p.x, p.y, p.z],
    orientation: normalize([o.x, o.y, o.z, o.w]),
    emulated: Boolean(emulatedPosition),
  };
}
