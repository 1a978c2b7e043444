// Runs a MicroPython script under the real interpreter (MicroPython's WebAssembly port, in Node):
//   node run.mjs SCRIPT.py [FILE ...]
// Each FILE is copied into the interpreter's filesystem under its base name first, so the script can open or
// import it (a firmware .py or an mpy-cross .mpy, a JSON script of datagrams). stdout and stderr pass through;
// an uncaught Python exception is printed and the exit status is 1.
import fs from "node:fs";
import path from "node:path";
import { loadMicroPython } from "@micropython/micropython-webassembly-pyscript";

const [script, ...files] = process.argv.slice(2);
const mp = await loadMicroPython({
  heapsize: 8 * 1024 * 1024,
  stdout: (line) => process.stdout.write(line + "\n"),
  stderr: (line) => process.stderr.write(line + "\n"),
});
for (const file of files) mp.FS.writeFile(path.basename(file), fs.readFileSync(file));
try {
  mp.runPython(fs.readFileSync(script, "utf8"));
} catch (error) {
  if (error.name !== "PythonError") throw error;
  process.stderr.write(error.message + "\n");
  process.exitCode = 1;
}
