import { test } from 'node:test';
import assert from 'node:assert/strict';
import { touchToStick, zoneOf, hourglassOutline, DEAD_ZONE, TURN_BAND } from '../src/hourglass.js';

test('a touch becomes a stick position with y up, clamped to the rim', () => {
  assert.deepEqual(touchToStick(150, 100, 100, 100, 100), [0.5, 0]);
  assert.deepEqual(touchToStick(100, 50, 100, 100, 100), [0, 0.5], 'up the screen is +y');
  const [x, y] = touchToStick(400, 100, 100, 100, 100);
  assert.ok(Math.abs(x - 1) < 1e-12 && y === 0, 'past the rim is on the rim');
  const [dx, dy] = touchToStick(300, -100, 100, 100, 100);
  assert.ok(Math.abs(Math.hypot(dx, dy) - 1) < 1e-12);
});

test('the zones are the dead centre, the turning band and the hourglass', () => {
  assert.equal(zoneOf([0, 0]), 'dead');
  assert.equal(zoneOf([DEAD_ZONE * 0.9, 0]), 'dead');
  assert.equal(zoneOf([0.8, 0.1]), 'turn');
  assert.equal(zoneOf([-0.8, -TURN_BAND]), 'turn');
  assert.equal(zoneOf([0.1, 0.7]), 'drive');
  assert.equal(zoneOf([0.3, -0.5]), 'drive');
});

test('the outline starts at the band and stays on the rim', () => {
  const { top, bottom } = hourglassOutline(10);
  assert.equal(top.length, 11);
  for (const [x, y] of top) {
    assert.ok(Math.abs(Math.hypot(x, y) - 1) < 1e-9);
    assert.ok(y >= TURN_BAND - 1e-9);
  }
  assert.ok(Math.abs(top[0][1] - TURN_BAND) < 1e-9);
  assert.deepEqual(bottom[3], [top[3][0], -top[3][1]]);
});
