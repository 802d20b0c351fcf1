// Opens the viewer at URL in headless Chromium (the system browser, driven by puppeteer-core),
// steps through the motion and prints a JSON report of what it saw: the console's errors, the
// timeline, and pixel counts that say whether frames differ and whether hands and object show.
// Usage: node viewer/test/check.mjs CHROMIUM URL [SCREENSHOT.png]
import { mkdtempSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import puppeteer from "puppeteer-core";

const [chromium, url, screenshot] = process.argv.slice(2);
if (!chromium || !url) {
  console.error("usage: check.mjs CHROMIUM URL [SCREENSHOT.png]");
  process.exit(2);
}
const profile = mkdtempSync(join(tmpdir(), "duethoi-viewer-chromium-"));
const browser = await puppeteer.launch({
  executablePath: chromium,
  headless: true,
  args: ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", `--user-data-dir=${profile}`,
         // WebGL through SwiftShader, the CPU renderer: the same on every machine.
         "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"],
});
const problems = [];
try {
  const page = await browser.newPage();
  await page.setViewport({ width: 640, height: 480 });
  page.on("console", (m) => { if (m.type() === "error") problems.push(`console: ${m.text()}`); });
  page.on("pageerror", (e) => problems.push(`page error: ${e.message}`));
  page.on("requestfailed", (r) => problems.push(`request failed: ${r.url()} ${r.failure()?.errorText}`));
  page.on("response", (r) => { if (r.status() >= 400) problems.push(`HTTP ${r.status()}: ${r.url()}`); });
  await page.goto(url, { waitUntil: "load" });
  await page.waitForFunction(() => window.duethoiViewer !== undefined, { timeout: 60000 });
  await page.evaluate(() => window.duethoiViewer.ready);
  const report = await page.evaluate(() => {
    const v = window.duethoiViewer;
    v.pause();
    const grab = () => {
      const c = v.render();
      const copy = document.createElement("canvas");
      [copy.width, copy.height] = [c.width, c.height];
      const g = copy.getContext("2d");
      g.drawImage(c, 0, 0);
      return g.getImageData(0, 0, c.width, c.height).data;
    };
    // Pixels whose colour changed by more than a little (JPEG-free, but antialiasing wobbles).
    const changed = (a, b) => {
      let n = 0;
      for (let i = 0; i < a.length; i += 4) {
        if (Math.abs(a[i] - b[i]) + Math.abs(a[i + 1] - b[i + 1]) + Math.abs(a[i + 2] - b[i + 2]) > 24) n++;
      }
      return n;
    };
    let contacts = null;
    for (let f = 0; f < v.frames; f++) {
      v.setFrame(f);
      if (v.contacts !== null) contacts = Math.max(contacts ?? 0, v.contacts);
    }
    v.setFrame(0);
    const first = grab();
    const middle = Math.floor(v.frames / 2);
    v.setFrame(middle);
    const shown = grab();
    v.setVisible("hands", false);
    const noHands = grab();
    v.setVisible("hands", true);
    v.setVisible("object", false);
    const noObject = grab();
    v.setVisible("object", true);
    v.setFrame(v.frames - 1);
    const last = grab();
    v.setFrame(middle);
    v.render();
    let handMeshes = 0;
    v.scene?.traverse((o) => { if (o.isSkinnedMesh) handMeshes++; });
    return {
      hand_meshes: handMeshes, frames: v.frames, fps: v.fps, text: v.text, errors: v.errors, pixels: first.length / 4,
      first_vs_last: changed(first, last), hand_pixels: changed(shown, noHands),
      object_pixels: changed(shown, noObject), contacts,
    };
  });
  if (screenshot) await page.screenshot({ path: screenshot });
  console.log(JSON.stringify({ ...report, problems }));
} finally {
  await browser.close();
  rmSync(profile, { recursive: true, force: true });
}
