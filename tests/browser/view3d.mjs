// The fit page's 3D view in the browser (issue 22, item 3), on a page that holds one
// `.view3d` element, WebGL through SwiftShader: the view gets ready; the canvas is not blank
// and, its range narrowed in the page, shows both ends of the colour map; a mouse drag changes the picture; a click on a
// point shows a deviation equal to the deviation cloud's (deviations.ply, read here with an
// independent PLY reader) at that point; the colour bar's labels are the 99th percentile of
// the inliers' |deviation| over the cloud, as the fit's plots clip. Screenshots go to OUT_DIR.

import { writeFileSync } from 'node:fs';
import { join } from 'node:path';

function check(ok, what) {
  if (!ok) throw new Error(what);
}

// The vertices of a binary little-endian PLY: {names, rows} with every property a float or
// uchar (as deviations.ply has).
export function readPly(buffer) {
  const text = buffer.subarray(0, Math.min(buffer.length, 4096)).toString('latin1');
  const end = text.indexOf('end_header\n');
  check(end > 0, 'deviations.ply: no end_header');
  const lines = text.slice(0, end).split('\n');
  check(lines.includes('format binary_little_endian 1.0'), 'deviations.ply: not binary little-endian');
  const count = Number(lines.find((l) => l.startsWith('element vertex ')).split(' ')[2]);
  const props = lines.filter((l) => l.startsWith('property ')).map((l) => l.split(' '));
  const size = { float: 4, uchar: 1 };
  const stride = props.reduce((s, p) => s + size[p[1]], 0);
  const names = props.map((p) => p[2]);
  const rows = [];
  let at = end + 'end_header\n'.length;
  for (let i = 0; i < count; i++, at += stride) {
    const row = {};
    let o = at;
    for (const p of props) {
      row[p[2]] = p[1] === 'float' ? buffer.readFloatLE(o) : buffer.readUInt8(o);
      o += size[p[1]];
    }
    rows.push(row);
  }
  return { names, rows };
}

// The q-quantile with linear interpolation between order statistics (src/stats.rs).
function quantile(values, q) {
  const v = [...values].sort((a, b) => a - b);
  const x = (v.length - 1) * q;
  const i = Math.floor(x);
  return i + 1 < v.length ? v[i] + (x - i) * (v[i + 1] - v[i]) : v[i];
}

// Shares of the canvas's pixels near the colour map's two ends, and of non-white pixels.
async function pixels(page) {
  return page.evaluate(() => {
    const c = document.querySelector('.view3d-canvas canvas');
    const copy = document.createElement('canvas');
    copy.width = c.width;
    copy.height = c.height;
    const g = copy.getContext('2d');
    g.drawImage(c, 0, 0);
    const d = g.getImageData(0, 0, c.width, c.height).data;
    const near = (i, rgb) => Math.abs(d[i] - rgb[0]) + Math.abs(d[i + 1] - rgb[1]) + Math.abs(d[i + 2] - rgb[2]) < 60;
    let blue = 0;
    let red = 0;
    let ink = 0;
    for (let i = 0; i < d.length; i += 4) {
      if (d[i] < 245 || d[i + 1] < 245 || d[i + 2] < 245) ink++;
      if (near(i, [5, 48, 97]) || near(i, [33, 102, 172])) blue++;
      if (near(i, [103, 0, 31]) || near(i, [178, 24, 43])) red++;
    }
    return { blue, red, ink, total: d.length / 4, url: c.toDataURL() };
  });
}

export async function checkView(page, { url, id, outDir, name }) {
  await page.waitForSelector('.view3d[data-ready]', { timeout: 60_000 });
  const root = page.locator('.view3d');
  const ready = await root.getAttribute('data-ready');
  check(ready === '1', `the 3D view did not start: ${await root.innerText()}`);
  const loadMs = Number(await root.getAttribute('data-load-ms'));
  const points = Number(await root.getAttribute('data-points'));
  console.log(`${name}: 3D view of ${points} points ready in ${loadMs} ms`);
  await page.screenshot({ path: join(outDir, `${name}-view3d.png`), fullPage: true });

  const before = await pixels(page);
  console.log(`${name}: ${before.ink} of ${before.total} pixels drawn, ${before.blue} at the blue end, ${before.red} at the red end`);
  check(before.ink > before.total / 100, `${name}: the canvas is blank (${before.ink} pixels drawn)`);
  // the range narrowed to 0.1 mm in the page: both ends of the colour map show (the default
  // range, the 99th percentile over every face, need not reach both on the faces in sight)
  await page.fill('.view3d-range', '0.1');
  await page.press('.view3d-range', 'Enter');
  const narrow = await pixels(page);
  console.log(`${name}: at ±0.1 mm ${narrow.blue} pixels at the blue end, ${narrow.red} at the red end`);
  check(narrow.blue > 20 && narrow.red > 20, `${name}: the canvas does not show both ends of the colour map (blue ${narrow.blue}, red ${narrow.red})`);
  check(await page.locator('.view3d-max').innerText() === '+0.1000 mm', `${name}: the colour bar did not follow the range`);
  await page.screenshot({ path: join(outDir, `${name}-view3d-narrow.png`), fullPage: true });
  // back to the default range: deviation again
  await page.selectOption('.view3d-mode', 'residual');
  await page.selectOption('.view3d-mode', 'deviation');

  // a drag turns the part
  const still = await pixels(page);
  await page.locator('.view3d-canvas canvas').scrollIntoViewIfNeeded();
  const box = await page.locator('.view3d-canvas canvas').boundingBox();
  await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
  await page.mouse.down();
  await page.mouse.move(box.x + box.width / 2 + 120, box.y + box.height / 2 + 40, { steps: 8 });
  await page.mouse.up();
  const after = await pixels(page);
  check(after.url !== still.url, `${name}: a mouse drag did not change the picture`);

  // a click on a point: the point the view projects nearest the canvas's middle
  const target = await page.evaluate(() => {
    const v = window.warpfitViews[0];
    const p = v.arrays['points.position'];
    const rect = v.renderer.domElement.getBoundingClientRect();
    const cam = v.camera;
    let best = null;
    const q = new (v.marker.position.constructor)();
    for (let i = 0; i < v.header.points; i += 7) {
      q.set(p[3 * i], p[3 * i + 1], p[3 * i + 2]).project(cam);
      const d = Math.hypot(q.x, q.y);
      if (!best || d < best.d) best = { d, x: rect.left + ((q.x + 1) / 2) * rect.width, y: rect.top + ((1 - q.y) / 2) * rect.height };
    }
    return best;
  });
  await page.mouse.click(target.x, target.y);
  const pick = page.locator('.view3d-pick');
  const picked = await pick.evaluate((e) => ({ ...e.dataset, text: e.textContent }));
  console.log(`${name}: clicked a point: ${picked.text}`);
  check(picked.deviation !== undefined, `${name}: a click on a point showed no deviation (${picked.text})`);

  // the deviation cloud of the same fit, read independently
  const ply = readPly(Buffer.from(await (await fetch(`${url}/api/fits/${id}/deviations.ply`)).arrayBuffer()));
  const [x, y, z] = [picked.x, picked.y, picked.z].map(Number);
  let nearest = null;
  for (const r of ply.rows) {
    const d = Math.hypot(r.x - x, r.y - y, r.z - z);
    if (!nearest || d < nearest.d) nearest = { d, r };
  }
  check(nearest.d < 1e-4, `${name}: the picked point is not in the deviation cloud (${nearest.d} mm away)`);
  const shown = Number(picked.deviation);
  check(Math.abs(shown - nearest.r.scalar_deviation) < 1e-6,
    `${name}: the view shows deviation ${shown} mm where the cloud has ${nearest.r.scalar_deviation} mm`);
  check(picked.text.includes(`deviation ${shown >= 0 ? '+' : ''}${shown.toFixed(4)} mm`),
    `${name}: the pick's text does not state the deviation: ${picked.text}`);

  // the colour bar: ± the 99th percentile of the inliers' |deviation| (the cloud holds every
  // point; the view at most 300 000 of them, all of them here)
  check(ply.rows.length === points, `${name}: the view holds ${points} points, the cloud ${ply.rows.length}`);
  const clip = quantile(ply.rows.filter((r) => r.scalar_inlier === 1).map((r) => Math.abs(r.scalar_deviation)), 0.99);
  const lo = await page.locator('.view3d-min').innerText();
  const hi = await page.locator('.view3d-max').innerText();
  check(lo === `${(-clip).toFixed(4)} mm` && hi === `+${clip.toFixed(4)} mm`,
    `${name}: colour bar ${lo} … ${hi}, the cloud's 99th percentile ${clip.toFixed(4)} mm`);
  await page.screenshot({ path: join(outDir, `${name}-view3d-picked.png`), fullPage: true });
  await page.locator('.view3d').screenshot({ path: join(outDir, `${name}-view3d-element.png`) });
  writeFileSync(join(outDir, `${name}-view3d.json`), JSON.stringify({ loadMs, points, picked, clip }, null, 1));
  return { loadMs, points };
}
