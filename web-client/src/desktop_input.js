// Keyboard and gamepad for a laptop: the base from WASD / arrows or the left stick, the arm from
// a virtual phone that the keys or the right stick move (so the server sees the same messages a
// phone sends, with the clutch held while the arm keys are).

/** Arm speed of the virtual phone: metres per second and radians per second. */
export const ARM_SPEED = 0.15;
export const TURN_SPEED = 0.8;

/** The keys and what they do (shown in the help overlay). */
export const KEY_HELP = [
  ['W / S or ↑ / ↓', 'drive forward / back'],
  ['A / D or ← / →', 'turn left / right'],
  ['I / K', 'hand forward / back'],
  ['J / L', 'hand left / right'],
  ['U / O', 'hand up / down'],
  ['Q / E', 'rotate hand left / right'],
  ['G or Space', 'grasp (toggle)'],
  ['R', 'arm reset'],
  ['Enter', 'start / finish episode'],
  ['H or ?', 'this help'],
];

const has = (keys, ...names) => names.some((n) => keys.has(n));

/** The joystick position the pressed keys (KeyboardEvent.code values) ask for, or null. */
export function keysToJoystick(keys) {
  const y = (has(keys, 'KeyW', 'ArrowUp') ? 1 : 0) - (has(keys, 'KeyS', 'ArrowDown') ? 1 : 0);
  const x = (has(keys, 'KeyD', 'ArrowRight') ? 1 : 0) - (has(keys, 'KeyA', 'ArrowLeft') ? 1 : 0);
  if (x === 0 && y === 0) return null;
  // Pure turning lies in the hourglass' band; driving keeps a little turn when both are held.
  return y === 0 ? [x * 0.9, 0] : [x * 0.5, y * 0.9];
}

/** The arm motion the keys ask for: [vx, vy, vz] in the tracking space and a yaw rate sign. */
export function keysToArm(keys) {
  const forward = (has(keys, 'KeyI') ? 1 : 0) - (has(keys, 'KeyK') ? 1 : 0);
  const right = (has(keys, 'KeyL') ? 1 : 0) - (has(keys, 'KeyJ') ? 1 : 0);
  const up = (has(keys, 'KeyU') ? 1 : 0) - (has(keys, 'KeyO') ? 1 : 0);
  const yaw = (has(keys, 'KeyQ') ? 1 : 0) - (has(keys, 'KeyE') ? 1 : 0);
  // Tracking space: x right, y up, z toward the operator (forward is -z).
  return { velocity: [right, up, -forward], yaw };
}

/** A gamepad's standard mapping to joystick and arm motion. */
export function gamepadToInput(axes, buttons) {
  const dead = (v) => (Math.abs(v) < 0.12 ? 0 : v);
  const [lx, ly, rx, ry] = [0, 1, 2, 3].map((i) => dead(axes[i] || 0));
  const pressed = (i) => Boolean(buttons[i] && buttons[i].pressed);
  const joystick = lx === 0 && ly === 0 ? null : [lx, -ly];
  const up = (pressed(5) ? 1 : 0) - (pressed(4) ? 1 : 0);
  return {
    joystick,
    arm: { velocity: [rx, up, ry], yaw: (pressed(14) ? 1 : 0) - (pressed(15) ? 1 : 0) },
    grasp: pressed(0),
    reset: pressed(1),
  };
}

/** A phone that only exists in the page: keys and sticks move it. */
export class VirtualPhone {
  constructor() {
    this.position = [0, 1.2, 0];
    this.yaw = 0;
  }

  /** Moves it for `dt` seconds; returns whether it moved (the clutch is held while it does). */
  step(arm, dt) {
    const moving = arm.velocity.some((v) => v !== 0) || arm.yaw !== 0;
    for (let i = 0; i < 3; i++) this.position[i] += arm.velocity[i] * ARM_SPEED * dt;
    this.yaw += arm.yaw * TURN_SPEED * dt;
    return moving;
  }

  /** As a control message's `phone`. */
  sample() {
    return {
      position: this.position.map((p) => Math.round(p * 1e5) / 1e5),
      orientation: [0, Math.sin(this.yaw / 2), 0, Math.cos(this.yaw / 2)],
      emulated: false,
    };
  }
}
