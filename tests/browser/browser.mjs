// The web page of `warpfit serve` in a real browser (Debian's chromium, driven by
// playwright-core), on a server started with a token: the upload form asks for the login;
// log in with the token (an HttpOnly, SameSite=Strict cookie), post a scan through the
// page's form, follow the fit's page until it is done, check that its plots loaded
// (naturalWidth > 0) and its 3D view works (view3d.mjs), find it in the list and open the
// study page. WebGL runs on SwiftShader; every request that would leave the server is blocked
// and fails the test. Screenshots go to OUT_DIR. Exits non-zero on failure.
//
// usage: node browser.mjs URL CAD.stl SCAN.xyz OUT_DIR TOKEN
import { chromium } from 'playwright-core';
import { checkView } from './view3d.mjs';
import { mkdtempSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';

const [url, cadPath, scanPath, outDir, token] = process.argv.slice(2);
if (!token) {
  console.error('usage: node browser.mjs URL CAD.stl SCAN.xyz OUT_DIR TOKEN');
  process.exit(2);
}

function check(ok, what) {
  if (!ok) throw new Error(what);
}

const profile = mkdtempSync(join(tmpdir(), 'warpfit-chromium-'));
const context = await chromium.launchPersistentContext(profile, {
  executablePath: '/usr/bin/chromium',
  headless: true,
  args: [
    '--headless', '--no-sandbox', '--use-angle=swiftshader', '--enable-unsafe-swiftshader',
    '--disable-quic', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync',
  ],
});
let failed = false;
try {
  const page = context.pages()[0] ?? (await context.newPage());
  const errors = [];
  page.on('pageerror', (e) => errors.push(String(e)));
  // console errors from the fit page on (the login's 401 above logs one on purpose)
  let consoleErrors = null;
  page.on('console', (m) => { if (consoleErrors && m.type() === 'error') consoleErrors.push(m.text()); });
  const origin = new URL(url).origin;
  const leaked = [];
  await context.route('**/*', (route) => {
    const u = new URL(route.request().url());
    if (u.origin === origin || u.protocol === 'data:' || u.protocol === 'blob:') return route.continue();
    leaked.push(u.href);
    return route.abort();
  });

  // without the login the page offers the login, not the upload form
  const first = await page.goto(`${url}/`);
  check(first && first.status() === 200, `GET / answered ${first && first.status()}`);
  check((await page.locator('form#post').count()) === 0, 'the upload form shows before the login');
  check((await page.locator('form#login').count()) === 1, 'no login form on the list');

  // a wrong token: 401, no cookie
  await page.fill('form#login input[name=token]', 'wrong');
  const wrong = await Promise.all([page.waitForNavigation(), page.click('form#login button')]);
  check(wrong[0] && wrong[0].status() === 401, `a wrong token answered ${wrong[0] && wrong[0].status()}`);

  await page.fill('form#login input[name=token]', token);
  await Promise.all([page.waitForURL(`${url}/`), page.click('form#login button')]);
  const cookies = await context.cookies(url);
  const c = cookies.find((k) => k.name === 'warpfit_token');
  check(c && c.httpOnly && c.sameSite === 'Strict', `the login cookie: ${JSON.stringify(cookies)}`);
  check(!(await page.evaluate(() => document.cookie)).includes('warpfit_token'), 'a script can read the cookie');

  // post a scan through the page
  check((await page.locator('form#post').count()) === 1, 'no upload form after the login');
  await page.setInputFiles('form#post input[name=cad]', cadPath);
  await page.setInputFiles('form#post input[name=scan]', scanPath);
  await page.fill('form#post input[name=effects]', 'curling');
  await page.fill('form#post input[name=factors]', 'material=PolyPor,binder_entry_pct=15,orientation_deg=0,scale=1');
  const [posted] = await Promise.all([page.waitForNavigation(), page.click('form#post button')]);
  check(posted && /\/fits\/[0-9a-f]{32}$/.test(page.url()),
    `posting the form answered ${posted && posted.status()} at ${page.url()}: ${await page.locator('body').innerText()}`);
  const id = page.url().split('/').pop();
  console.log(`posted fit ${id} through the page`);

  // the fit's page refreshes itself until the fit is done
  const deadline = Date.now() + 180_000;
  for (;;) {
    const status = (await page.locator('#status').innerText()).trim();
    if (status === 'done') break;
    check(status !== 'failed', `the fit failed: ${await page.locator('p.failed').innerText().catch(() => '')}`);
    check(Date.now() < deadline, `the fit is still ${status} after 180 s`);
    await page.waitForTimeout(500);
    await page.reload();
  }
  await page.waitForLoadState('load');
  const plots = await page.$$eval('img.plot', (imgs) =>
    imgs.map((i) => ({ id: i.id, complete: i.complete, width: i.naturalWidth, height: i.naturalHeight })));
  console.log('plots:', JSON.stringify(plots));
  check(plots.length === 3, `expected 3 plots on the fit page, found ${plots.length}`);
  for (const p of plots) {
    check(p.complete && p.width > 0 && p.height > 0, `plot ${p.id} did not load (naturalWidth ${p.width})`);
  }
  await page.screenshot({ path: join(outDir, 'fit.png'), fullPage: true });
  consoleErrors = [];
  await checkView(page, { url, id, outDir, name: 'fit-page' });
  check(consoleErrors.length === 0, `console errors on the fit page: ${consoleErrors.join('; ')}`);

  const list = await page.goto(`${url}/`);
  check(list && list.status() === 200, `GET / answered ${list && list.status()}`);
  const row = page.locator(`a.fit[href="/fits/${id}"]`);
  check((await row.count()) === 1, 'the list does not link the posted fit');
  const listText = await page.locator('table#fits').innerText();
  check(listText.includes('curling') && listText.includes('±'), `the list shows no parameters ± errors:\n${listText}`);
  await page.screenshot({ path: join(outDir, 'list.png'), fullPage: true });

  const study = await page.goto(`${url}/study`);
  check(study && study.status() === 200, `GET /study answered ${study && study.status()}`);
  await page.screenshot({ path: join(outDir, 'study.png'), fullPage: true });
  check(errors.length === 0, `page errors: ${errors.join('; ')}`);
  check(leaked.length === 0, `requests that left the server: ${leaked.join(', ')}`);
  console.log(`browser test passed; screenshots in ${outDir}`);
} catch (e) {
  console.error(`browser test FAILED: ${e.message}`);
  failed = true;
} finally {
  await context.close();
  rmSync(profile, { recursive: true, force: true });
}
process.exit(failed ? 1 : 0);
