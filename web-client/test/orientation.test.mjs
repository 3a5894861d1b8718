import { test } from 'node:test';
import assert from 'node:assert/strict';
import {
  multiply, axisAngle, rotate, normalize, deviceToEarth, trackingOrientation, headingOf, xrPoseSample,
} from '../src/orientation.js';

const close = (a, b, eps = 1e-9) => a.every((v, i) => Math.abs(v - b[i]) < eps);
const sameRotation = (a, b) => close(normalize(a), normalize(b), 1e-6);

test('quaternion basics: a quarter turn about z takes x to y', () => {
  const q = axisAngle([0, 0, 1], Math.PI / 2);
  assert.ok(close(rotate(q, [1, 0, 0]), [0, 1, 0]));
  assert.ok(sameRotation(multiply(q, q), axisAngle([0, 0, 1], Math.PI)));
  assert.ok(Math.abs(Math.hypot(...normalize([0, 0, 2, -2])) - 1) < 1e-12);
  assert.ok(normalize([0, 0, 2, -2])[3] > 0, 'w is kept non-negative');
});

test('DeviceOrientation angles follow the W3C Z-X-Y convention', () => {
  // Flat on a table, top edge north: the device frame is the Earth frame.
  assert.ok(sameRotation(deviceToEarth(0, 0, 0), [0, 0, 0, 1]));
  // Upright, screen toward the operator: the device's y (up the screen) points up.
  assert.ok(close(rotate(deviceToEarth(0, 90, 0), [0, 1, 0]), [0, 0, 1]));
  // alpha turns about the vertical.
  assert.ok(close(rotate(deviceToEarth(90, 0, 0), [0, 1, 0]), [-1, 0, 0]));
});

test('an upright phone at the latch heading reads as the identity in the tracking space', () => {
  for (const heading of [0, 37, 90, -120]) {
    const q = trackingOrientation(heading, 90, 0, 0, heading);
    assert.ok(sameRotation(q, [0, 0, 0, 1]), `heading ${heading}: ${q}`);
    assert.ok(Math.abs(headingOf(heading, 90, 0, 0) - heading) < 1e-6 || Math.abs(Math.abs(headingOf(heading, 90, 0, 0) - heading) - 360) < 1e-6);
  }
});

test('turning the phone left (alpha up) turns it about the tracking y axis, whatever the heading', () => {
  for (const heading of [0, 140]) {
    const q = trackingOrientation(heading + 20, 90, 0, 0, heading);
    assert.ok(sameRotation(q, axisAngle([0, 1, 0], (20 * Math.PI) / 180)), `${q}`);
  }
});

test('tilting the top of the phone away from the operator pitches it about tracking x', () => {
  // beta from 90 to 70: the top edge leans away (toward -z).
  const q = trackingOrientation(0, 70, 0, 0, 0);
  const up = rotate(q, [0, 1, 0]);
  assert.ok(up[2] < -0.3 && up[1] > 0.9, `${up}`);
});

test('in landscape the screen frame, not the device frame, is reported', () => {
  // Upright in landscape (turned 90 degrees to the left, screen angle 90): gamma -90.
  const q = trackingOrientation(0, 0, -90, 90, headingOf(0, 0, -90, 90));
  assert.ok(sameRotation(q, [0, 0, 0, 1]), `${q}`);
});

test('a WebXR pose passes through as position and unit orientation, flagged when emulated', () => {
  const sample = xrPoseSample({ position: { x: 0.1, y: 1.2, z: -0.3 }, orientation: { x: 0, y: 0, z: 0, w: -2 } }, true);
  assert.deepEqual(sample.position, [0.1, 1.2, -0.3]);
  assert.ok(close(sample.orientation, [0, 0, 0, 1]), `${sample.orientation}`);
  assert.equal(sample.emulated, true);
});
