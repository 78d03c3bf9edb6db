// Validates glTF / GLB files with the Khronos glTF validator (npm package `gltf-validator`).
//
// Usage: node tools/gltf-validate.mjs FILE.glb [FILE...]
// The package is looked up in $GLTF_VALIDATOR_DIR/node_modules (e.g. after
// `npm install gltf-validator` in that folder), else next to this script as usual.
// Prints a summary and every issue; exits 0 when no file has errors, 1 when any has errors,
// 2 on usage errors or when the validator cannot be loaded.

import { readFileSync } from "node:fs";
import { createRequire } from "node:module";
import { basename, join, resolve } from "node:path";

const files = process.argv.slice(2);
if (files.length === 0) {
  console.error("usage: node tools/gltf-validate.mjs FILE.glb [FILE...]");
  process.exit(2);
}

let validator;
try {
  const base = process.env.GLTF_VALIDATOR_DIR
    ? join(resolve(process.env.GLTF_VALIDATOR_DIR), "package.json")
    : import.meta.url;
  validator = createRequire(base)("gltf-validator");
} catch (err) {
  console.error(
    `cannot load gltf-validator (run \`npm install gltf-validator\` in a folder and set GLTF_VALIDATOR_DIR to it): ${err.message}`,
  );
  process.exit(2);
}

const severities = ["error", "warning", "info", "hint"];
let failed = false;
for (const file of files) {
  let bytes;
  try {
    bytes = new Uint8Array(readFileSync(file));
  } catch (err) {
    console.error(`cannot read ${file}: ${err.message}`);
    process.exit(2);
  }
  const report = await validator.validateBytes(bytes, {
    uri: basename(file),
    maxIssues: 0, // report every issue
    // A GLB carries its buffer inside; any external reference is itself a problem.
    externalResourceFunction: (uri) => Promise.reject(new Error(`external resource ${uri}`)),
  });
  const issues = report.issues;
  console.log(
    `${file}: ${issues.numErrors} errors, ${issues.numWarnings} warnings, ` +
      `${issues.numInfos} infos, ${issues.numHints} hints (validator ${report.validatorVersion})`,
  );
  for (const m of issues.messages) {
    console.log(`  ${severities[m.severity] ?? m.severity} ${m.code} at ${m.pointer ?? m.offset ?? ""}: ${m.message}`);
  }
  if (issues.numErrors > 0) {
    failed = true;
  }
}
process.exit(failed ? 1 : 0);
