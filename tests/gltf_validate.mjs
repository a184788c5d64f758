// Validate a .glb with the Khronos glTF-Validator; prints its JSON report to stdout.
import { readFileSync } from "node:fs";
import validator from "gltf-validator";

const bytes = new Uint8Array(readFileSync(process.argv[2]));
const report = await validator.validateBytes(bytes, { maxIssues: 0 });
process.stdout.write(JSON.stringify(report));
