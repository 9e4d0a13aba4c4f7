// The live map (GET /ui) in a real headless Chromium (Debian's `chromium`, driven by
// playwright-core): a running `pursuit serve` (auth on) with two vehicles simulated
// over HTTP observations (exact unicycle arcs tracking their plans), one with a moving
// obstacle. Checks from the DOM that both vehicles, their plans, targets and the
// obstacle with its velocity arrow are drawn and that the page follows the event
// stream; keeps a screenshot. Run by scripts/ui-test (which starts the server).
//
//   node scripts/ui-test.mjs URL TOKEN SCREENSHOT
import { chromium } from "playwright-core";

const [url, token, shot] = process.argv.slice(2);
const auth = { Authorization: `Bearer ${token}`, "Content-Type": "application/json" };
const api = async (method, path, body) => {
  const r = await fetch(url + path, { method, headers: auth, body: body && JSON.stringify(body) });
  const text = await r.text();
  if (!r.ok) throw new Error(`${method} ${path}: ${r.status} ${text}`);
  return JSON.parse(text);
};
const fail = (msg) => { console.error("ui-test: FAIL:", msg); process.exit(1); };

// Two simulated vehicles.
const cars = {
  "ui-a": { x: 0, y: 0, th: 0, mission: { target: { x: 4, y: 1, vx: -0.1, vy: 0.05 }, obstacles: [] } },
  "ui-b": { x: 0, y: -2, th: 0.3, mission: { target: { x: 3, y: -3, vx: 0, vy: 0.1 },
            obstacles: [{ shape: "circle", x: 1.5, y: -2.3, radius: 0.25, vx: 0, vy: 0.1 }] } },
};
let t = 0, plans = {};
for (const [id, c] of Object.entries(cars)) {
  await api("PUT", `/v1/vehicles/${id}`, { limits: { v_max: 0.5, omega_max: 1.5 }, planner: "decoupled" });
}
const observe = async () => {
  for (const [id, c] of Object.entries(cars)) {
    const r = await api("POST", `/v1/vehicles/${id}/observations`,
      { t, pose: { x: c.x, y: c.y, theta: c.th }, odometry: { v: c.v || 0, omega: c.w || 0 } });
    if (r.plan) plans[id] = r.plan;
    const p = plans[id];
    let v = 0, w = 0;
    if (p) for (const q of p.trajectory) { if (q.t <= t - p.t0) { v = q.v; w = q.omega; } else break; }
    const dt = 0.05;
    if (Math.abs(w) < 1e-9) { c.x += v * Math.cos(c.th) * dt; c.y += v * Math.sin(c.th) * dt; }
    else { const th1 = c.th + w * dt; c.x += v / w * (Math.sin(th1) - Math.sin(c.th)); c.y -= v / w * (Math.cos(th1) - Math.cos(c.th)); c.th = th1; }
    c.v = v; c.w = w;
  }
  t += 0.05;
};
for (let k = 0; k < 4; k++) await observe();

const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  args: ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage"],
});
try {
  const page = await browser.newPage({ viewport: { width: 1100, height: 700 } });
  const errors = [];
  page.on("pageerror", (e) => errors.push(String(e)));
  await page.goto(`${url}/ui#token=${token}`);
  await page.waitForFunction(() => document.getElementById("status").textContent.startsWith("2 vehicle"), null, { timeout: 20000 });
  // Missions and observations after the page is open: the page must follow the stream.
  for (const [id, c] of Object.entries(cars)) await api("PUT", `/v1/vehicles/${id}/mission`, c.mission);
  const deadline = Date.now() + 30000;
  let dom;
  for (;;) {
    await observe();
    dom = await page.evaluate(() => ({
      vehicles: [...document.querySelectorAll("#map g.vehicle")].map((g) => ({ id: g.dataset.id, mode: g.dataset.mode })),
      plans: [...document.querySelectorAll("#map polyline.plan")].map((p) => ({ id: p.dataset.vehicle, seq: +p.dataset.seq, mode: p.dataset.mode, points: +p.dataset.points })),
      targets: [...document.querySelectorAll("#map g.target")].map((g) => g.dataset.vehicle),
      obstacles: [...document.querySelectorAll("#map g.obstacle-group")].map((g) => ({ id: g.dataset.vehicle, arrows: g.querySelectorAll(".arrow").length })),
      rows: [...document.querySelectorAll("#fleet tbody tr")].map((r) => r.dataset.id),
      events: +document.body.dataset.events,
    }));
    const moving = dom.plans.filter((p) => p.points >= 2 && p.mode !== "stopped").map((p) => p.id);
    if (["ui-a", "ui-b"].every((id) => moving.includes(id)) && dom.targets.length === 2 && dom.obstacles.length === 1) break;
    if (Date.now() > deadline) fail(`not everything drawn within 30 s: ${JSON.stringify(dom)}`);
    await new Promise((r) => setTimeout(r, 50));
  }
  const ids = dom.vehicles.map((v) => v.id).sort();
  if (JSON.stringify(ids) !== JSON.stringify(["ui-a", "ui-b"])) fail(`vehicles drawn: ${ids}`);
  if (dom.obstacles[0].id !== "ui-b" || dom.obstacles[0].arrows !== 1) fail(`obstacle: ${JSON.stringify(dom.obstacles)}`);
  if (JSON.stringify(dom.rows) !== JSON.stringify(["ui-a", "ui-b"])) fail(`table rows: ${dom.rows}`);
  // The drawn plan is the vehicle's current one (the stream kept up).
  for (const id of ["ui-a", "ui-b"]) {
    const cur = await api("GET", `/v1/vehicles/${id}/plan`);
    const seen = dom.plans.find((p) => p.id === id).seq;
    if (seen > cur.seq || seen < cur.seq - 50) fail(`${id}: page shows plan ${seen}, service has ${cur.seq}`);
  }
  if (errors.length) fail(`page errors: ${errors}`);
  await page.screenshot({ path: shot });
  console.log(`ui-test: ok: ${JSON.stringify({ vehicles: dom.vehicles, plans: dom.plans, events: dom.events })}; screenshot ${shot}`);
} finally {
  await browser.close();
}
