// The web page of `warpfit serve` in a real browser (Debian's chromium, driven by
// playwright-core): post a fit over the API, wait for it, load the list, open the fit, check
// that its plots loaded (naturalWidth > 0) and save screenshots. Exits non-zero on failure.
//
// usage: node browser.mjs URL CAD.stl SCAN.xyz OUT_DIR
import { chromium } from 'playwright-core';
import { mkdtempSync, readFileSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { basename, join } from 'node:path';

const [url, cadPath, scanPath, outDir] = process.argv.slice(2);
if (!outDir) {
  console.error('usage: node browser.mjs URL CAD.stl SCAN.xyz OUT_DIR');
  process.exit(2);
}

function check(ok, what) {
  if (!ok) throw new Error(what);
}

async function postFit() {
  const form = new FormData();
  form.append('cad', new Blob([readFileSync(cadPath)]), basename(cadPath));
  form.append('scan', new Blob([readFileSync(scanPath)]), basename(scanPath));
  form.append('effects', 'curling');
  form.append('factors', 'material=PolyPor,binder_entry_pct=15,orientation_deg=0,scale=1');
  const r = await fetch(`${url}/api/fits`, { method: 'POST', body: form });
  const body = await r.json();
  check(r.status === 202 && body.status === 'queued', `POST /api/fits: ${r.status} ${JSON.stringify(body)}`);
  const deadline = Date.now() + 180_000;
  for (;;) {
    const v = await (await fetch(`${url}/api/fits/${body.id}`)).json();
    if (v.status === 'done') return body.id;
    check(v.status !== 'failed', `the fit failed: ${v.error}`);
    check(Date.now() < deadline, `the fit is still ${v.status} after 180 s`);
    await new Promise((res) => setTimeout(res, 200));
  }
}

const id = await postFit();
console.log(`fit ${id} done`);

const profile = mkdtempSync(join(tmpdir(), 'warpfit-chromium-'));
const context = await chromium.launchPersistentContext(profile, {
  executablePath: '/usr/bin/chromium',
  headless: true,
  args: [
    '--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync',
  ],
});
let failed = false;
try {
  const page = context.pages()[0] ?? (await context.newPage());
  const errors = [];
  page.on('pageerror', (e) => errors.push(String(e)));

  const list = await page.goto(`${url}/`);
  check(list && list.status() === 200, `GET / answered ${list && list.status()}`);
  const row = page.locator(`a.fit[href="/fits/${id}"]`);
  check((await row.count()) === 1, 'the list does not link the posted fit');
  const listText = await page.locator('table#fits').innerText();
  check(listText.includes('curling') && listText.includes('±'), `the list shows no parameters ± errors:\n${listText}`);
  await page.screenshot({ path: join(outDir, 'list.png'), fullPage: true });

  await Promise.all([page.waitForURL(`${url}/fits/${id}`), row.click()]);
  await page.waitForLoadState('load');
  const plots = await page.$$eval('img.plot', (imgs) =>
    imgs.map((i) => ({ id: i.id, complete: i.complete, width: i.naturalWidth, height: i.naturalHeight })));
  console.log('plots:', JSON.stringify(plots));
  check(plots.length === 3, `expected 3 plots on the fit page, found ${plots.length}`);
  for (const p of plots) {
    check(p.complete && p.width > 0 && p.height > 0, `plot ${p.id} did not load (naturalWidth ${p.width})`);
  }
  await page.screenshot({ path: join(outDir, 'fit.png'), fullPage: true });

  const study = await page.goto(`${url}/study`);
  check(study && study.status() === 200, `GET /study answered ${study && study.status()}`);
  await page.screenshot({ path: join(outDir, 'study.png'), fullPage: true });
  check(errors.length === 0, `page errors: ${errors.join('; ')}`);
  console.log(`browser test passed; screenshots in ${outDir}`);
} catch (e) {
  console.error(`browser test FAILED: ${e.message}`);
  failed = true;
} finally {
  await context.close();
  rmSync(profile, { recursive: true, force: true });
}
process.exit(failed ? 1 : 0);
