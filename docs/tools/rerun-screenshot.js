// The README's picture of a run in Rerun (issue 17): the web viewer of the
// pinned rerun-sdk, rendered by headless Chromium (software WebGL) and
// captured once it has loaded. Not part of the tests. Made by:
//   teleop run scenarios/ch5-regulation.toml --lockstep --set duration_s=12 --rerun save=ch5.rrd
//   rerun --serve-web ch5.rrd --web-viewer-port 9090 --port 9876 &
//   apt-get install chromium; npm install playwright-core@1.64.1
//   node docs/tools/rerun-screenshot.js \
//     'http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A9876%2Fproxy&renderer=webgl' \
//     docs/rerun-ch5-regulation.png 40000
// Arguments: URL, output PNG, milliseconds to wait for the viewer to load.
const { chromium } = require('playwright-core');
(async () => {
  const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: ['--no-sandbox', '--use-angle=swiftshader', '--enable-unsafe-swiftshader'] });
  const page = await browser.newPage({ viewport: { width: 1600, height: 900 } });
  await page.goto(process.argv[2]);
  await page.waitForTimeout(Number(process.argv[4] || 30000));
  await page.screenshot({ path: process.argv[3] });
  await browser.close();
})();
