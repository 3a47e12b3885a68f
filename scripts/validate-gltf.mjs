// Validate glTF 2.0 / GLB files with the Khronos glTF-Validator (npm `gltf-validator`).
//
// Usage: node scripts/validate-gltf.mjs [--all] FILE...   (scripts/validate-gltf.sh installs it)
// Prints, per file, the number of errors / warnings / infos / hints and the messages
// (severity, code, JSON pointer, text), grouped by code: the count and the first 5 of each
// (all of them with --all). Exits 1 if any file has errors (or cannot be read or parsed),
// 2 on bad usage.
//
// The validator package is found through GLTF_VALIDATOR_DIR (the package folder), default
// ~/.cache/stablescore/npm/node_modules/gltf-validator.

import { createRequire } from 'node:module';
import { readFile } from 'node:fs/promises';
import path from 'node:path';
import os from 'node:os';

const SEVERITY = ['error', 'warning', 'info', 'hint'];

const args = process.argv.slice(2);
const showAll = args.includes('--all');
const files = args.filter((a) => a !== '--all');
const PER_CODE = 5;
if (files.length === 0) {
  console.error('usage: validate-gltf.mjs FILE.glb|FILE.gltf...');
  process.exit(2);
}

const validatorDir = process.env.GLTF_VALIDATOR_DIR
  ?? path.join(os.homedir(), '.cache/stablescore/npm/node_modules/gltf-validator');
let validator;
try {
  validator = createRequire(import.meta.url)(validatorDir);
} catch (e) {
  console.error(`cannot load gltf-validator from ${validatorDir}: ${e.message}`);
  console.error('run scripts/validate-gltf.sh (it installs the validator) or set GLTF_VALIDATOR_DIR');
  process.exit(2);
}

let failed = 0;
const total = { files: 0, errors: 0, warnings: 0, infos: 0, hints: 0 };
for (const file of files) {
  total.files += 1;
  let bytes;
  try {
    bytes = new Uint8Array(await readFile(file));
  } catch (e) {
    console.log(`${file}: cannot read: ${e.message}`);
    failed += 1;
    continue;
  }
  let report;
  try {
    report = await validator.validateBytes(bytes, {
      uri: path.basename(file),
      maxIssues: 0, // no limit
      externalResourceFunction: (uri) =>
        readFile(path.resolve(path.dirname(file), decodeURIComponent(uri))).then(
          (b) => new Uint8Array(b),
        ),
    });
  } catch (e) {
    console.log(`${file}: validator could not parse it: ${e}`);
    failed += 1;
    continue;
  }
  const is = report.issues;
  total.errors += is.numErrors;
  total.warnings += is.numWarnings;
  total.infos += is.numInfos;
  total.hints += is.numHints;
  console.log(
    `${file}: ${is.numErrors} errors, ${is.numWarnings} warnings, ${is.numInfos} infos, ${is.numHints} hints`,
  );
  const byCode = new Map();
  for (const m of is.messages) {
    const key = `${SEVERITY[m.severity] ?? m.severity} ${m.code}`;
    if (!byCode.has(key)) byCode.set(key, []);
    byCode.get(key).push(m);
  }
  for (const [key, ms] of byCode) {
    console.log(`  ${key} (${ms.length}x)`);
    for (const m of showAll ? ms : ms.slice(0, PER_CODE)) {
      console.log(`    ${m.pointer ?? ''}: ${m.message}`);
    }
    if (!showAll && ms.length > PER_CODE) console.log(`    ... ${ms.length - PER_CODE} more (--all shows them)`);
  }
  if (is.numErrors > 0) failed += 1;
}
console.log(
  `${total.files} files (validator ${validator.version()}): ${total.errors} errors, ` +
    `${total.warnings} warnings, ${total.infos} infos, ${total.hints} hints; ${failed} files failed`,
);
process.exit(failed > 0 ? 1 : 0);
