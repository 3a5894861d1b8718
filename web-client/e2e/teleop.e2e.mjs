// End to end in headless Chromium against a running server (the Rust test
// server/tests/web_client.rs starts it): the page connects, the head video decodes at the
// configured size, a joystick drag moves the base and device-orientation events turn the hand
// (both seen in the server's telemetry), grasp and reset work, and an episode finished from the
// page is in the admin episode list. Screenshots of both views at a phone's viewport are saved.
//
// MOMART_URL, MOMART_ADMIN_TOKEN, MOMART_VIEW (WIDTHxHEIGHT), MOMART_SCREENSHOTS (a folder),
// CHROMIUM (default /usr/bin/chromium).

import { chromium } from 'playwright-core';
import assert from 'node:assert/strict';
import { mkdirSync } from 'node:fs';
import { join } from 'node:path';

const url = process.env.MOMART_URL;
const admin = process.env.MOMART_ADMIN_TOKEN;
const [width, height] = (process.env.MOMART_VIEW || '640x480').split('x').map(Number);
const shots = process.env.MOMART_SCREENSHOTS || 'screenshots';
mkdirSync(shots, { recursive: true });

const step = (what) => console.log(`e2e: ${what}`);
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

async function until(what, f, timeoutMs = 15000) {
  const start = Date.now();
  for (;;) {
    const value = await f();
    if (value) return value;
    if (Date.now() - start > timeoutMs) throw new Error(`timed out waiting for ${what}`);
    await sleep(100);
  }
}

const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
  args: [
    '--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--disable-background-networking',
    '--disable-component-update', '--disable-sync', '--no-first-run',
    '--disable-features=WebRtcHideLocalIpsWithMdns',
    '--autoplay-policy=no-user-gesture-required',
  ],
});
try {
  const context = await browser.newContext({
    viewport: { width: 390, height: 844 },
    deviceScaleFactor: 2,
    isMobile: true,
    hasTouch: true,
  });
  const page = await context.newPage();
  page.on('console', (m) => m.type() === 'error' && console.log(`page: ${m.text()}`));
  page.on('pageerror', (e) => {
    throw e;
  });
  await page.goto(`${url}/`);

  step('pick a task and connect');
  await page.fill('#operator', 'e2e operator');
  await page.selectOption('#task-choice', 'table-cleanup-to-sink');
  await page.click('#go');
  await until('the link', async () => (await page.textContent('#link')) === 'connected');
  await until('the task in the HUD', async () => (await page.textContent('#task')) === 'table cleanup to sink');
  await page.evaluate(() => localStorage.setItem('momart.helped', '1'));
  await page.evaluate(() => document.getElementById('help').open && document.getElementById('help').close());

  const video = () =>
    page.evaluate(async () => {
      const stats = await window.momartLink.peer().getStats();
      const inbound = [...stats.values()].filter((s) => s.type === 'inbound-rtp' && s.kind === 'video');
      return inbound.map((s) => ({ mid: s.mid, decoded: s.framesDecoded || 0, width: s.frameWidth, height: s.frameHeight }));
    });
  step('video frames decode at the configured size');
  const decoded = await until('decoded frames', async () => {
    const v = await video();
    const head = v.find((s) => s.width === width);
    return head && head.decoded >= 20 ? v : null;
  });
  const head = decoded.find((s) => s.width === width);
  assert.equal(head.height, height, JSON.stringify(decoded));
  assert.ok(decoded.length === 2, `two video tracks: ${JSON.stringify(decoded)}`);
  const videoSize = await page.evaluate(() => [document.getElementById('head').videoWidth, document.getElementById('head').videoHeight]);
  assert.deepEqual(videoSize, [width, height]);
  await page.screenshot({ path: join(shots, 'manipulation-view.png') });
  await page.setViewportSize({ width: 844, height: 390 });
  await sleep(300);
  await page.screenshot({ path: join(shots, 'manipulation-view-landscape.png') });
  await page.setViewportSize({ width: 390, height: 844 });

  const status = () => page.evaluate(() => (window.momartEvents || []).filter((e) => e.type === 'status').at(-1));
  step('start an episode');
  await page.click('#start');
  await until('recording', async () => (await status())?.recording === true);
  const before = await status();

  step('drag the joystick forward');
  const pad = await page.locator('#joystick').boundingBox();
  const [cx, cy] = [pad.x + pad.width / 2, pad.y + pad.height / 2];
  await page.mouse.move(cx, cy);
  await page.mouse.down();
  await page.mouse.move(cx, cy - pad.height * 0.4, { steps: 5 });
  await sleep(300);
  assert.ok(await page.evaluate(() => document.body.classList.contains('navigation')), 'holding the joystick shows the navigation view');
  const big = await page.locator('#joystick').boundingBox();
  await page.mouse.move(big.x + big.width / 2, big.y + big.height * 0.15, { steps: 3 });
  await page.screenshot({ path: join(shots, 'navigation-view.png') });
  await sleep(2500);
  await page.mouse.up();
  assert.ok(await page.evaluate(() => document.body.classList.contains('manipulation')), 'releasing returns to the manipulation view');
  const driven = await until('a later status', async () => {
    const s = await status();
    return s && s.step > before.step + 40 ? s : null;
  });
  const moved = Math.hypot(driven.base[0] - before.base[0], driven.base[1] - before.base[1]);
  assert.ok(moved > 0.2, `the base moved ${moved} m`);

  step('turn the phone with the clutch held');
  const orient = (alpha) =>
    page.evaluate((a) => window.dispatchEvent(new DeviceOrientationEvent('deviceorientation', { alpha: a, beta: 90, gamma: 0 })), alpha);
  await orient(0);
  const clutch = await page.locator('#clutch').boundingBox();
  await page.mouse.move(clutch.x + clutch.width / 2, clutch.y + clutch.height / 2);
  await page.mouse.down();
  for (let i = 0; i <= 30; i++) {
    await orient(i);
    await sleep(33);
  }
  await sleep(300);
  await page.mouse.up();
  const rotationBefore = driven.hand_rotation;
  const turned = await until('a status after the turn', async () => {
    const s = await status();
    return s && s.step > driven.step + 20 ? s : null;
  });
  const angle = (a, b) => 2 * Math.acos(Math.min(1, Math.abs(a.reduce((sum, v, i) => sum + v * b[i], 0))));
  const turnedBy = angle(rotationBefore, turned.hand_rotation);
  assert.ok(turnedBy > 0.15, `the hand turned ${turnedBy} rad`);

  step('grasp and arm reset');
  await page.click('#grasp');
  await until('grasping', async () => (await status())?.grasping === true);
  assert.equal(await page.getAttribute('#grasp', 'aria-pressed'), 'true');
  await page.click('#reset');
  let left = turnedBy;
  await until(`the arm back home (${left.toFixed(2)} rad away)`, async () => {
    const s = await status();
    if (s && s.step > turned.step) left = angle(before.hand_rotation, s.hand_rotation);
    return left < turnedBy / 2;
  }, 20000);

  step('finish the episode from the page');
  await page.click('#finish');
  await until('not recording', async () => (await status())?.recording === false);
  const episodes = await (await fetch(`${url}/api/admin/episodes`, { headers: { Authorization: `Bearer ${admin}` } })).json();
  assert.equal(episodes.episodes.length, 1, JSON.stringify(episodes.summary));
  assert.equal(episodes.episodes[0].source.operator, 'e2e operator');
  step('ok');
} finally {
  await browser.close();
}
