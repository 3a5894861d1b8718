import { test } from 'node:test';
import assert from 'node:assert/strict';
import { keysToJoystick, keysToArm, gamepadToInput, VirtualPhone, ARM_SPEED } from '../src/desktop_input.js';
import { zoneOf } from '../src/hourglass.js';

test('keys drive through the hourglass zones', () => {
  assert.equal(keysToJoystick(new Set()), null);
  assert.equal(zoneOf(keysToJoystick(new Set(['KeyW']))), 'drive');
  assert.equal(zoneOf(keysToJoystick(new Set(['ArrowLeft']))), 'turn');
  assert.ok(keysToJoystick(new Set(['KeyS']))[1] < 0);
  const [x] = keysToJoystick(new Set(['KeyW', 'KeyD']));
  assert.ok(x > 0);
});

test('arm keys move a virtual phone, forward being away from the operator', () => {
  const phone = new VirtualPhone();
  const z0 = phone.position[2];
  assert.equal(phone.step(keysToArm(new Set()), 0.1), false);
  assert.equal(phone.step(keysToArm(new Set(['KeyI'])), 0.5), true);
  assert.ok(Math.abs(phone.position[2] - (z0 - 0.5 * ARM_SPEED)) < 1e-9);
  phone.step(keysToArm(new Set(['KeyQ'])), 0.5);
  const { orientation } = phone.sample();
  assert.ok(orientation[1] > 0 && Math.abs(Math.hypot(...orientation) - 1) < 1e-9, 'a turn about y (up)');
});

test('a gamepad maps sticks, shoulders and buttons', () => {
  const buttons = Array.from({ length: 16 }, () => ({ pressed: false }));
  buttons[0].pressed = true;
  buttons[5].pressed = true;
  const input = gamepadToInput([0.05, -0.9, 0.5, 0], buttons);
  assert.deepEqual(input.joystick, [0, 0.9], 'stick up is forward; a small deflection is dead');
  assert.deepEqual(input.arm.velocity, [0.5, 1, 0]);
  assert.equal(input.grasp, true);
  assert.equal(input.reset, false);
  assert.equal(gamepadToInput([0, 0, 0, 0], []).joystick, null);
});
