// Validate a glTF/GLB file with the Khronos glTF validator (npm "gltf-validator").
// Usage: node tests/gltf_validate.mjs FILE
// Prints the validator's JSON report on stdout; exit status 0 when the report
// has no errors, 1 when it has, 2 when the validator could not run.
// The package is resolved from NODE_PATH (tests/test_viewers.py puts
// .ci/node_modules there) or else the global npm folder (npm install -g gltf-validator).
import { createRequire } from "node:module";
import { execSync } from "node:child_process";
import fs from "node:fs";
import path from "node:path";

const require = createRequire(import.meta.url);
let validator;
try {
  validator = require("gltf-validator");
} catch {
  const root = execSync("npm root -g", { encoding: "utf8" }).trim();
  validator = require(path.join(root, "gltf-validator"));
}

const file = process.argv[2];
if (!file) {
  console.error("usage: node gltf_validate.mjs FILE");
  process.exit(2);
}
const full = path.resolve(file);
try {
  const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(full)), {
    uri: path.basename(full),
    maxIssues: 100,
    externalResourceFunction: (uri) =>
      fs.promises.readFile(path.resolve(path.dirname(full), decodeURIComponent(uri))),
  });
  console.log(JSON.stringify(report, null, 2));
  process.exit(report.issues.numErrors === 0 ? 0 : 1);
} catch (err) {
  console.error(String(err));
  process.exit(2);
}
