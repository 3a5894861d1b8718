// The `control` channel: the page's latest input, sent at a steady rate with a sequence number
// (the server keeps only the newest). Nothing is sent while the page is hidden, so the server's
// dead-man stop engages.

export const PROTOCOL_VERSION = 1;
/** Sends per second: above the server's 20 Hz, so every tick sees fresh input. */
export const CONTROL_HZ = 30;

/** What the operator is doing right now. */
export class ControlState {
  constructor(firstSeq = Date.now()) {
    // From the clock, so a reloaded page continues above the sequence the server last saw.
    this.seq = firstSeq;
    /** [x, y] in the unit disk while the joystick is held, else null. */
    this.joystick = null;
    /** Whether the "move arm" clutch is held. */
    this.clutch = false;
    /** {position: [x,y,z] | null, orientation: [x,y,z,w], emulated} or null. */
    this.phone = null;
  }

  /** The next control message (JSON text). */
  message() {
    this.seq += 1;
    return JSON.stringify({
      v: PROTOCOL_VERSION,
      seq: this.seq,
      clutch: this.clutch,
      phone: this.phone,
      joystick: this.joystick,
    });
  }
}

/** An `events` message (JSON text): `{"v":1,"type":...}` plus fields. */
export function eventMessage(type, fields = {}) {
  return JSON.stringify({ v: PROTOCOL_VERSION, type, ...fields });
}

/**
 * Calls `send(text)` CONTROL_HZ times a second with the state's next message while `active()`.
 * Returns a function that stops it.
 */
export function startSending(state, send, active, setIntervalFn = setInterval, clearIntervalFn = clearInterval) {
  const timer = setIntervalFn(() => {
    if (active()) send(state.message());
  }, 1000 / CONTROL_HZ);
  return () => clearIntervalFn(timer);
}
