// The operator's page: picks a session, connects, shows the head camera, and turns touches,
// phone motion, keys and gamepads into control messages.

import { touchToStick, zoneOf, hourglassOutline, DEAD_ZONE, TURN_BAND } from './hourglass.js';
import { trackingOrientation, headingOf, xrPoseSample } from './orientation.js';
import { ControlState, eventMessage, startSending } from './control.js';
import { KEY_HELP, keysToJoystick, keysToArm, gamepadToInput, VirtualPhone } from './desktop_input.js';
import { fetchTasks, openSession, closeSession, connect, ServerError } from './link.js';

const $ = (id) => document.getElementById(id);
const control = new ControlState();
let link = null;
let recording = false;
let grasping = false;
let heading = 0;
let lastOrientation = null;
let lastFrameAt = performance.now();
const virtualPhone = new VirtualPhone();
const keys = new Set();
// The inputs; each frame combines them into `control` (touch beats keys beats gamepad).
let touchStick = null;
let clutchHeld = false;
let sensedPhone = null;
// While a WebXR session runs, its 6-DoF poses replace DeviceOrientation.
let xrActive = false;

// ---- the session -------------------------------------------------------------------------

async function showPicker() {
  const params = new URLSearchParams(location.search);
  const invite = params.get('invite');
  let tasks;
  try {
    tasks = await fetchTasks();
  } catch (e) {
    banner(`The server does not answer: ${e.message}`);
    return;
  }
  const fill = (select, names) => {
    select.replaceChildren(...names.map((n) => new Option(n.replaceAll('-', ' '), n)));
  };
  fill($('task-choice'), tasks.tasks.filter((t) => t !== 'lift-bowl'));
  fill($('layout-choice'), tasks.layouts);
  if (params.get('task')) $('task-choice').value = params.get('task');
  $('operator').value = params.get('operator') || localStorage.getItem('momart.operator') || '';
  if (invite) {
    $('operator-row').hidden = true;
    $('operator').required = false;
    $('picker-invite').hidden = false;
    $('invited-name').textContent = 'an invited operator';
  }
  $('picker').showModal();
  $('picker').querySelector('form').onsubmit = async (e) => {
    e.preventDefault();
    if ($('go').disabled) return;
    $('go').disabled = true;
    await askMotionPermission();
    const choice = invite
      ? { invite, task: $('task-choice').value, layout: $('layout-choice').value }
      : { operator: $('operator').value.trim(), task: $('task-choice').value, layout: $('layout-choice').value };
    try {
      const session = await openSession(choice);
      if (!invite) localStorage.setItem('momart.operator', choice.operator);
      sessionStorage.setItem('momart.session', JSON.stringify(session));
      $('picker').close();
      start(session);
    } catch (err) {
      const why = err instanceof ServerError && err.status === 503 ? 'The server is full: try again in a minute.' : err.message;
      $('picker-error').textContent = why;
      $('picker-error').hidden = false;
      $('go').disabled = false;
    }
  };
}

function start(session) {
  link = connect(session, {
    onState(state, detail) {
      // Buttons wait for the link: a press while reconnecting would be lost.
      document.body.classList.toggle('offline', state !== 'connected');
      const el = $('link');
      el.textContent = state;
      el.className = `state ${state}`;
      if (state === 'connected') banner(null);
      else if (state === 'reconnecting') banner(`Reconnecting… (${detail || 'link lost'})`);
      else if (state === 'ended') {
        sessionStorage.removeItem('momart.session');
        banner(`${detail}. Reload the page to start a new session.`);
      }
    },
    onTrack(id, stream) {
      const video = $(id === 'wrist' ? 'wrist' : 'head');
      video.srcObject = stream;
      video.play().catch(() => {});
    },
    onEvent: onServerEvent,
  });
  window.momartLink = link;
  startSending(control, (text) => link.sendControl(text), () => document.visibilityState === 'visible');
  setInterval(() => link.sendEvent(eventMessage('ping', { id: Date.now() })), 1000);
  if (!localStorage.getItem('momart.helped')) showHelp();
}

// ---- what the server says ----------------------------------------------------------------

function onServerEvent(e) {
  switch (e.type) {
    case 'task':
      $('task').textContent = e.name.replaceAll('-', ' ');
      $('stage').textContent = '';
      break;
    case 'stage':
      $('stage').textContent = `✓ ${e.name.replaceAll('_', ' ')}`;
      break;
    case 'success':
      $('stage').textContent = '★ solved';
      break;
    case 'status':
      recording = e.recording;
      grasping = e.grasping;
      $('elapsed').textContent = `${e.elapsed_s.toFixed(1)} s`;
      $('rec').hidden = !recording;
      $('start').hidden = recording;
      $('finish').hidden = !recording;
      $('discard').hidden = !recording;
      $('grasp').setAttribute('aria-pressed', String(grasping));
      $('grasp').textContent = grasping ? 'Release' : 'Grasp';
      break;
    case 'latency':
      $('rtt').textContent = `rtt ${e.rtt_ms.toFixed(0)} ms · frame ${e.frame_age_ms.toFixed(0)} ms`;
      break;
    case 'contacts':
      flashContacts(e.contacts);
      break;
    case 'error':
      banner(e.message);
      break;
    default:
      break;
  }
  // For the end-to-end test and for debugging from the console.
  window.momartEvents = (window.momartEvents || []).concat([e]).slice(-200);
}

/** Which screen edge a robot part is nearest to, as the head camera sees it. */
function edgeOf(part) {
  if (/^l_|left/.test(part)) return 'left';
  if (/^r_|right/.test(part)) return 'right';
  if (/base|wheel|caster/.test(part)) return 'bottom';
  return 'top';
}

function flashContacts(contacts) {
  if (!contacts.length) return;
  for (const c of contacts) {
    const el = document.querySelector(`.edge.${edgeOf(c.robot_part)}`);
    el.classList.add('flash');
    setTimeout(() => el.classList.remove('flash'), 60);
  }
  if (navigator.vibrate) navigator.vibrate(40);
}

function banner(text) {
  $('banner').hidden = !text;
  $('banner').textContent = text || '';
}

// ---- touch: joystick and buttons ---------------------------------------------------------

function drawHourglass() {
  const canvas = $('hourglass');
  const rect = canvas.getBoundingClientRect();
  canvas.width = rect.width * devicePixelRatio;
  canvas.height = rect.height * devicePixelRatio;
  const g = canvas.getContext('2d');
  const r = canvas.width / 2;
  const at = ([x, y]) => [r + x * r, r - y * r];
  const { top, bottom } = hourglassOutline();
  g.fillStyle = 'rgba(255, 179, 0, 0.25)';
  for (const outline of [top, bottom]) {
    g.beginPath();
    g.moveTo(r, r);
    for (const p of outline) g.lineTo(...at(p));
    g.closePath();
    g.fill();
  }
  g.fillStyle = 'rgba(120, 180, 255, 0.25)';
  g.fillRect(0, r - TURN_BAND * r, canvas.width, 2 * TURN_BAND * r);
  g.fillStyle = 'rgba(255, 255, 255, 0.9)';
  g.beginPath();
  g.arc(r, r, DEAD_ZONE * r, 0, 2 * Math.PI);
  g.fill();
}

function setupJoystick() {
  const pad = $('joystick');
  let pointer = null;
  // The stick's centre is where the finger came down: the pad grows under it into the
  // navigation view, and a touch off its centre must not start the robot.
  let origin = null;
  const move = (e) => {
    const r = pad.getBoundingClientRect().width / 2;
    const stick = touchToStick(e.clientX, e.clientY, origin[0], origin[1], r);
    touchStick = stick;
    $('knob').style.left = `${50 + stick[0] * 50}%`;
    $('knob').style.top = `${50 - stick[1] * 50}%`;
    pad.dataset.zone = zoneOf(stick);
  };
  pad.addEventListener('pointerdown', (e) => {
    pointer = e.pointerId;
    origin = [e.clientX, e.clientY];
    pad.setPointerCapture(pointer);
    document.body.classList.replace('manipulation', 'navigation');
    touchStick = [0, 0];
    requestAnimationFrame(drawHourglass);
  });
  pad.addEventListener('pointermove', (e) => {
    if (e.pointerId === pointer) move(e);
  });
  const release = (e) => {
    if (e.pointerId !== pointer) return;
    pointer = null;
    touchStick = null;
    $('knob').style.left = '50%';
    $('knob').style.top = '50%';
    document.body.classList.replace('navigation', 'manipulation');
    requestAnimationFrame(drawHourglass);
  };
  pad.addEventListener('pointerup', release);
  pad.addEventListener('pointercancel', release);
}

function hold(button, onDown, onUp) {
  button.addEventListener('pointerdown', (e) => {
    button.setPointerCapture(e.pointerId);
    onDown();
  });
  button.addEventListener('pointerup', onUp);
  button.addEventListener('pointercancel', onUp);
}

function send(type) {
  if (link) link.sendEvent(eventMessage(type));
}

function setupButtons() {
  $('grasp').onclick = () => send('grasp_toggle');
  $('reset').onclick = () => send('arm_reset');
  $('start').onclick = () => send('episode_start');
  $('finish').onclick = () => send('episode_finish');
  $('discard').onclick = () => {
    if (confirm('Discard this episode? It is kept aside, not in the dataset.')) send('episode_discard');
  };
  $('help-button').onclick = showHelp;
  $('change-task').onclick = async () => {
    const session = JSON.parse(sessionStorage.getItem('momart.session') || 'null');
    sessionStorage.removeItem('momart.session');
    if (link) link.close();
    // The server finishes an open episode when the session ends.
    if (session) await closeSession(session).catch(() => {});
    location.reload();
  };
  hold(
    $('clutch'),
    () => {
      // The frame faces where the operator faces now, so "forward" is away from them.
      if (lastOrientation && !xrActive) {
        heading = headingOf(...lastOrientation);
        // The first message with the clutch held must already be in the new frame.
        sensedPhone = orientationSample(lastOrientation);
      }
      clutchHeld = true;
      $('clutch').classList.add('held');
    },
    () => {
      clutchHeld = false;
      $('clutch').classList.remove('held');
    },
  );
}

// ---- phone motion ------------------------------------------------------------------------

async function askMotionPermission() {
  // iOS asks once, from a tap, in a secure context.
  const D = window.DeviceOrientationEvent;
  if (D && typeof D.requestPermission === 'function') {
    const answer = await D.requestPermission().catch(() => 'denied');
    if (answer !== 'granted') banner('Motion sensors are off: the arm can only be moved with a keyboard or gamepad.');
  }
}

function setupOrientation() {
  window.addEventListener('deviceorientation', (e) => {
    if (xrActive || (e.alpha === null && e.beta === null)) return;
    const angle = (screen.orientation && screen.orientation.angle) || window.orientation || 0;
    lastOrientation = [e.alpha, e.beta, e.gamma, angle];
    sensedPhone = orientationSample(lastOrientation);
  });
}

function orientationSample([alpha, beta, gamma, angle]) {
  return { position: null, orientation: trackingOrientation(alpha, beta, gamma, angle, heading), emulated: false };
}

/** Offers 6-DoF tracking where the browser has WebXR `immersive-ar` (Android Chrome, ARCore). */
async function setupWebXR() {
  if (!navigator.xr || !(await navigator.xr.isSessionSupported('immersive-ar').catch(() => false))) return;
  const button = $('xr');
  button.hidden = false;
  button.onclick = async () => {
    try {
      const session = await navigator.xr.requestSession('immersive-ar', {
        requiredFeatures: ['local'],
        optionalFeatures: ['dom-overlay'],
        domOverlay: { root: document.body },
      });
      // An immersive session only runs its frame loop with a layer to draw into: a clear one,
      // so the camera passthrough shows (and the page over it, as a DOM overlay).
      const gl = document.createElement('canvas').getContext('webgl', { xrCompatible: true });
      await session.updateRenderState({ baseLayer: new XRWebGLLayer(session, gl) });
      // The `local` space's axes are the tracking space the server expects.
      const space = await session.requestReferenceSpace('local');
      xrActive = true;
      button.textContent = '6-DoF on';
      session.addEventListener('end', () => {
        xrActive = false;
        sensedPhone = null;
        button.textContent = '6-DoF';
      });
      const onFrame = (_, frame) => {
        const layer = session.renderState.baseLayer;
        gl.bindFramebuffer(gl.FRAMEBUFFER, layer.framebuffer);
        gl.clearColor(0, 0, 0, 0);
        gl.clear(gl.COLOR_BUFFER_BIT);
        const pose = frame.getViewerPose(space);
        if (pose) sensedPhone = xrPoseSample(pose.transform, pose.emulatedPosition);
        // The window's own animation frames may pause during the session.
        updateControl();
        session.requestAnimationFrame(onFrame);
      };
      session.requestAnimationFrame(onFrame);
    } catch (e) {
      banner(`6-DoF tracking is not available: ${e.message}`);
    }
  };
}

// ---- keyboard and gamepad ----------------------------------------------------------------

let desktopStick = null;
let desktopArmMoving = false;

/** Combines the inputs into the next control message (touch beats keys and gamepad). */
function updateControl() {
  control.joystick = touchStick || desktopStick;
  control.clutch = clutchHeld || desktopArmMoving;
  control.phone = desktopArmMoving ? virtualPhone.sample() : sensedPhone;
}

function setupDesktop() {
  const table = $('keys');
  table.replaceChildren(
    ...KEY_HELP.map(([k, what]) => {
      const row = document.createElement('tr');
      row.innerHTML = `<td><kbd>${k}</kbd></td><td>${what}</td>`;
      return row;
    }),
  );
  window.addEventListener('keydown', (e) => {
    const typing = e.target instanceof HTMLInputElement || e.target instanceof HTMLSelectElement;
    if (typing || e.repeat || document.querySelector('dialog[open]')) return;
    // The page's keys only: no button activation by Space or Enter on top of them.
    if (['Space', 'Enter', 'KeyG', 'KeyR'].includes(e.code)) e.preventDefault();
    keys.add(e.code);
    if (e.code === 'KeyG' || e.code === 'Space') send('grasp_toggle');
    if (e.code === 'KeyR') send('arm_reset');
    if (e.code === 'Enter') send(recording ? 'episode_finish' : 'episode_start');
    if (e.code === 'KeyH' || e.key === '?') showHelp();
  });
  window.addEventListener('keyup', (e) => keys.delete(e.code));
  window.addEventListener('blur', () => keys.clear());
  let last = performance.now();
  let pads = [false, false];
  const tick = (now) => {
    const dt = Math.min((now - last) / 1000, 0.1);
    last = now;
    let arm = keysToArm(keys);
    let stick = keysToJoystick(keys);
    const pad = navigator.getGamepads ? [...navigator.getGamepads()].find(Boolean) : null;
    if (pad) {
      const input = gamepadToInput(pad.axes, pad.buttons);
      stick = stick || input.joystick;
      if (input.arm.velocity.some((v) => v !== 0) || input.arm.yaw) arm = input.arm;
      if (input.grasp && !pads[0]) send('grasp_toggle');
      if (input.reset && !pads[1]) send('arm_reset');
      pads = [input.grasp, input.reset];
    }
    desktopStick = stick;
    desktopArmMoving = virtualPhone.step(arm, dt);
    updateControl();
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
}

// ---- the camera feed ---------------------------------------------------------------------

function watchFeed() {
  const video = $('head');
  const onFrame = () => {
    lastFrameAt = performance.now();
    video.requestVideoFrameCallback(onFrame);
  };
  if ('requestVideoFrameCallback' in HTMLVideoElement.prototype) video.requestVideoFrameCallback(onFrame);
  else video.addEventListener('timeupdate', () => (lastFrameAt = performance.now()));
  setInterval(() => {
    const connected = $('link').textContent === 'connected';
    const stalledFor = performance.now() - lastFrameAt;
    if (connected && stalledFor > 6000 && link) {
      lastFrameAt = performance.now();
      link.reconnect('the camera feed stalled');
    } else if (connected && stalledFor > 2000) banner('The camera feed stalled…');
    else if (connected && $('banner').textContent.startsWith('The camera feed')) banner(null);
  }, 500);
}

function showHelp() {
  localStorage.setItem('momart.helped', '1');
  if (!$('help').open) $('help').showModal();
}

// ---- start -------------------------------------------------------------------------------

setupJoystick();
setupButtons();
setupOrientation();
setupWebXR();
setupDesktop();
watchFeed();
drawHourglass();
window.addEventListener('resize', drawHourglass);
const resumed = sessionStorage.getItem('momart.session');
if (resumed) {
  start(JSON.parse(resumed));
  // iOS asks for the motion sensors again on every load, and only from a tap.
  document.addEventListener('pointerup', askMotionPermission, { once: true });
} else showPicker();
