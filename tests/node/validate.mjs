// Run the Khronos glTF-Validator on one or more .gltf/.glb files.
//
// usage: node validate.mjs FILE [FILE ...]
// Prints one JSON object {"<FILE>": <validator report>, ...} on stdout. External resources
// (.bin, images) are read relative to each input file, URI-decoded as the spec requires.
// A file the validator cannot even start on (unreadable, unknown format) gets
// {"fatal": "<message>"} instead of a report. Exit code 0 unless the arguments are wrong.
import fs from 'node:fs';
import path from 'node:path';
import * as validator from 'gltf-validator';

async function validateFile(file) {
  const full = path.resolve(file);
  let data;
  try {
    data = new Uint8Array(fs.readFileSync(full));
  } catch (err) {
    return { fatal: String(err) };
  }
  try {
    return await validator.validateBytes(data, {
      uri: path.basename(full),
      maxIssues: 0, // unlimited: callers compare counts of codes between files
      writeTimestamp: false, // deterministic output
      externalResourceFunction: (uri) =>
        fs.promises.readFile(path.resolve(path.dirname(full), decodeURIComponent(uri)))
          .then((buf) => new Uint8Array(buf)),
    });
  } catch (err) {
    return { fatal: String(err) };
  }
}

const files = process.argv.slice(2);
if (files.length === 0) {
  console.error('usage: node validate.mjs FILE [FILE ...]');
  process.exit(2);
}
const out = {};
for (const file of files) {
  out[file] = await validateFile(file);
}
process.stdout.write(JSON.stringify(out));
