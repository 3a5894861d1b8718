import { test } from 'node:test';
import assert from 'node:assert/strict';
import { ControlState, eventMessage, startSending, CONTROL_HZ } from '../src/control.js';

test('control messages carry the version, a growing seq and the latest input', () => {
  assert.ok(new ControlState().seq >= Date.now() - 1000, 'a new page counts on from the clock');
  const state = new ControlState(0);
  const first = JSON.parse(state.message());
  assert.deepEqual(first, { v: 1, seq: 1, clutch: false, phone: null, joystick: null });
  state.joystick = [0.2, 0.8];
  state.clutch = true;
  state.phone = { position: null, orientation: [0, 0, 0, 1], emulated: false };
  const second = JSON.parse(state.message());
  assert.equal(second.seq, 2);
  assert.deepEqual(second.joystick, [0.2, 0.8]);
  assert.equal(second.clutch, true);
  assert.deepEqual(second.phone.orientation, [0, 0, 0, 1]);
});

test('events are versioned and typed', () => {
  assert.deepEqual(JSON.parse(eventMessage('grasp_toggle')), { v: 1, type: 'grasp_toggle' });
  assert.deepEqual(JSON.parse(eventMessage('ping', { id: 7 })), { v: 1, type: 'ping', id: 7 });
});

test('sending runs at a steady rate and pauses while the page is hidden', () => {
  let tick = null;
  let period = 0;
  const sent = [];
  let visible = true;
  const stop = startSending(
    new ControlState(0),
    (t) => sent.push(JSON.parse(t).seq),
    () => visible,
    (f, ms) => {
      tick = f;
      period = ms;
      return 1;
    },
    () => {
      tick = null;
    },
  );
  assert.ok(Math.abs(period - 1000 / CONTROL_HZ) < 1e-9 && CONTROL_HZ > 20);
  tick();
  tick();
  visible = false;
  tick();
  visible = true;
  tick();
  assert.deepEqual(sent, [1, 2, 3], 'nothing is sent (and no seq used) while hidden');
  stop();
  assert.equal(tick, null);
});
