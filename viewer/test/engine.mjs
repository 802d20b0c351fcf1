// Opens the viewer page at URL (with ?engine: the engine's WebAssembly package and the shipped
// weights beside it) in headless Chromium (the system browser, driven by puppeteer-core), waits
// for the model to load, generates and plays the motion of each jobs-file line in the page, and
// prints a JSON array of {json: the duethoi.motion/1 text, seconds: the generation's time,
// frames: the frames the viewer then plays, backend: where the engine ran}, or the page's
// errors. With ?engine=webgpu the browser gets WebGPU on SwiftShader, its software Vulkan device
// (a machine without a GPU has no other).
// Usage: node viewer/test/engine.mjs CHROMIUM URL JOB...
import { mkdtempSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import puppeteer from "puppeteer-core";

const [chromium, url, ...jobs] = process.argv.slice(2);
if (!chromium || !url || !jobs.length) {
  console.error("usage: engine.mjs CHROMIUM URL JOB...");
  process.exit(2);
}
const profile = mkdtempSync(join(tmpdir(), "duethoi-engine-chromium-"));
const webgpu = new URL(url).searchParams.get("engine") === "webgpu"
  ? ["--enable-unsafe-webgpu", "--enable-features=Vulkan", "--use-vulkan=swiftshader", "--use-webgpu-adapter=swiftshader"]
  : ["--disable-gpu"];
const browser = await puppeteer.launch({
  executablePath: chromium,
  headless: true,
  protocolTimeout: 600000,
  args: ["--no-sandbox", ...webgpu, "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", `--user-data-dir=${profile}`],
});
const problems = [];
let code = 0;
try {
  const page = await browser.newPage();
  page.on("console", (m) => { if (m.type() === "error") problems.push(`console: ${m.text()}`); });
  page.on("pageerror", (e) => problems.push(`page error: ${e.message}`));
  page.on("response", (r) => { if (r.status() >= 400) problems.push(`HTTP ${r.status()}: ${r.url()}`); });
  await page.goto(url, { waitUntil: "load" });
  await page.waitForFunction(() => window.duethoiViewer !== undefined, { timeout: 60000 });
  const backend = await page.evaluate(() => window.duethoiViewer.engine);
  if (!backend) throw new Error("the page loaded no engine");
  const motions = [];
  for (const job of jobs) {
    motions.push(await page.evaluate(async (line) => {
      const out = await window.duethoiViewer.generate(JSON.parse(line));
      return { ...out, frames: window.duethoiViewer.frames };
    }, job));
    motions[motions.length - 1].backend = backend;
  }
  if (problems.length) throw new Error(problems.join("\n"));
  process.stdout.write(JSON.stringify(motions));
} catch (e) {
  console.error(`${e.message || e}\n${problems.join("\n")}`);
  code = 1;
} finally {
  await browser.close();
  rmSync(profile, { recursive: true, force: true });
}
process.exit(code);
