// The page's connection to its session: HTTPS to open the session and to signal (offer in one
// POST, answer back; no WebSocket, which Safari refuses to a self-signed certificate), then one
// RTCPeerConnection with the two video tracks and the two data channels. A dropped connection is
// made again with a new offer to the same session: the server resumes the session and episode.

/** Thrown for answers the operator must read (server full, wrong token, ...). */
export class ServerError extends Error {
  constructor(status, message) {
    super(message);
    this.status = status;
  }
}

async function request(method, path, { token, body } = {}) {
  const headers = { 'Content-Type': 'application/json' };
  if (token) headers.Authorization = `Bearer ${token}`;
  const response = await fetch(path, { method, headers, body: body === undefined ? undefined : body });
  const text = await response.text();
  if (!response.ok) {
    let message = text;
    try {
      message = JSON.parse(text).error || text;
    } catch {
      // not JSON: keep the text
    }
    throw new ServerError(response.status, message || `${response.status} ${response.statusText}`);
  }
  return text ? JSON.parse(text) : null;
}

/** The tasks and layouts a session can pick. */
export function fetchTasks() {
  return request('GET', '/api/tasks');
}

/** Opens a session: {task, layout, operator} or {invite}. Returns {id, token, ice_servers}. */
export function openSession(choice) {
  return request('POST', '/api/sessions', { body: JSON.stringify(choice) });
}

/** Ends a session (its episode is finished). */
export function closeSession(session) {
  return request('DELETE', `/api/sessions/${session.id}`, { token: session.token });
}

function gathered(pc, timeoutMs) {
  if (pc.iceGatheringState === 'complete') return Promise.resolve();
  return new Promise((resolve) => {
    const done = () => {
      if (pc.iceGatheringState === 'complete') {
        pc.removeEventListener('icegatheringstatechange', done);
        resolve();
      }
    };
    pc.addEventListener('icegatheringstatechange', done);
    // Send what was gathered so far rather than wait for an unreachable STUN server.
    setTimeout(resolve, timeoutMs);
  });
}

/**
 * Keeps a WebRTC connection to `session` up. `handlers`: onState(state, detail), onTrack(id,
 * stream), onEvent(json), onOpen(). Returns {sendControl(text), sendEvent(text), close()}.
 */
export function connect(session, handlers) {
  let pc = null;
  let control = null;
  let events = null;
  let closed = false;
  let retryMs = 500;
  let retryTimer = null;

  const state = (s, detail) => handlers.onState && handlers.onState(s, detail);

  async function attempt() {
    if (closed) return;
    state('connecting');
    const iceServers = (session.ice_servers || []).map((s) => ({
      urls: s.urls,
      username: s.username,
      credential: s.credential,
    }));
    pc = new RTCPeerConnection({ iceServers });
    const mine = pc;
    control = pc.createDataChannel('control', { ordered: false, maxRetransmits: 0 });
    events = pc.createDataChannel('events');
    events.onopen = () => {
      retryMs = 500;
      state('connected');
      if (handlers.onOpen) handlers.onOpen();
    };
    events.onmessage = (m) => {
      try {
        handlers.onEvent(JSON.parse(m.data));
      } catch {
        // a message the page cannot read: ignore it
      }
    };
    // First video section: the head camera; second: the wrist camera.
    const head = pc.addTransceiver('video', { direction: 'recvonly' });
    const wrist = pc.addTransceiver('video', { direction: 'recvonly' });
    pc.ontrack = (e) => {
      const id = e.transceiver === head ? 'head' : e.transceiver === wrist ? 'wrist' : e.track.id;
      handlers.onTrack(id, new MediaStream([e.track]));
    };
    pc.onconnectionstatechange = () => {
      if (mine !== pc) return;
      if (pc.connectionState === 'failed') retry('the link failed');
      else if (pc.connectionState === 'disconnected') {
        // ICE often recovers by itself from `disconnected` (a Wi-Fi hiccup): give it 3 s.
        state('reconnecting', 'the link is interrupted');
        setTimeout(() => {
          if (mine === pc && pc.connectionState !== 'connected') retry('the link dropped');
        }, 3000);
      } else if (pc.connectionState === 'connected' && events && events.readyState === 'open') state('connected');
    };
    try {
      await pc.setLocalDescription(await pc.createOffer());
      await gathered(pc, 3000);
      const answer = await request('POST', `/api/sessions/${session.id}/offer`, {
        token: session.token,
        body: JSON.stringify(pc.localDescription),
      });
      if (mine !== pc || closed) return;
      await pc.setRemoteDescription(answer);
    } catch (e) {
      if (e instanceof ServerError && (e.status === 403 || e.status === 404 || e.status === 401)) {
        // The session is gone or not ours: retrying cannot help.
        state('ended', e.message);
        closed = true;
        return;
      }
      retry(e.message);
    }
  }

  function retry(reason) {
    if (closed) return;
    if (pc) pc.close();
    pc = null;
    state('reconnecting', reason);
    clearTimeout(retryTimer);
    retryTimer = setTimeout(attempt, retryMs);
    retryMs = Math.min(retryMs * 2, 5000);
  }

  attempt();
  return {
    sendControl(text) {
      if (control && control.readyState === 'open') control.send(text);
    },
    sendEvent(text) {
      if (events && events.readyState === 'open') {
        events.send(text);
        return true;
      }
      return false;
    },
    peer() {
      return pc;
    },
    /** Makes the connection again (the feed stalled). */
    reconnect(reason) {
      retry(reason);
    },
    close() {
      closed = true;
      clearTimeout(retryTimer);
      if (pc) pc.close();
      pc = null;
      state('closed');
    },
  };
}
