// Validates one .glb/.gltf with the Khronos glTF validator and prints its report as JSON.
// Usage: node tools/gltf-validator/validate.mjs FILE
import { readFile } from "node:fs/promises";
import validator from "gltf-validator";

const path = process.argv[2];
if (!path) {
  console.error("usage: validate.mjs FILE");
  process.exit(2);
}
const bytes = new Uint8Array(await readFile(path));
const report = await validator.validateBytes(bytes, { maxIssues: 100 });
console.log(JSON.stringify(report.issues));
