// Opens the viewer in headless Chromium (playwright-core driving the system's Chromium: no
// browser download) and saves a screenshot once the run it watches has reached a sim time.
//
// Usage: node shoot.mjs --page URL --out FILE [--at-s 12] [--timeout-s 60]
//        [--chromium /usr/bin/chromium]
// The page (index.html) keeps its live state in window.viewer; this waits on its simTime.
import fs from "node:fs";
import os from "node:os";
import path from "node:path";
import { chromium } from "playwright-core";

const args = Object.fromEntries(
  process.argv.slice(2).reduce((acc, a, i, all) => {
    if (a.startsWith("--")) acc.push([a.slice(2), all[i + 1]]);
    return acc;
  }, []),
);
if (!args.page || !args.out) {
  console.error("usage: node shoot.mjs --page URL --out FILE [--at-s 12] [--timeout-s 60]");
  process.exit(2);
}
const atS = Number(args["at-s"] ?? 12);
const timeoutMs = 1000 * Number(args["timeout-s"] ?? 60);

const profile = fs.mkdtempSync(path.join(os.tmpdir(), "arm-viewer-chromium-"));
const context = await chromium.launchPersistentContext(profile, {
  executablePath: args.chromium ?? "/usr/bin/chromium",
  headless: true,
  viewport: { width: 1280, height: 800 },
  args: [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
  ],
});
try {
  const page = context.pages()[0] ?? (await context.newPage());
  page.on("pageerror", (e) => console.error(`shoot: page error: ${e.message}`));
  await page.goto(args.page);
  await page.waitForFunction((at) => (window.viewer?.simTime ?? 0) >= at, atS, {
    timeout: timeoutMs,
    polling: 50,
  });
  // Two redraws (20 Hz), so the canvases show that moment.
  await page.waitForTimeout(120);
  await page.screenshot({ path: args.out });
  const v = await page.evaluate(() => ({ simTime: window.viewer.simTime, messages: window.viewer.messages }));
  console.log(`shoot: ${args.out} at sim time ${v.simTime.toFixed(2)} s, ${v.messages} messages`);
} finally {
  await context.close();
  fs.rmSync(profile, { recursive: true, force: true });
}
