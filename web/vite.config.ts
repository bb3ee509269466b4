// Vite build of the dashboard. ReDoc's standalone bundle is copied into dist/redoc/ and
// Swagger UI 5 into dist/swagger/, so that /redoc and /docs work without the internet.
// Every text file of the build is also written precompressed beside itself (name.gz,
// name.br), which the server sends to browsers that accept them (server/static.py).
import { readFileSync, writeFileSync } from "node:fs";
import { createRequire } from "node:module";
import { join } from "node:path";
import { brotliCompressSync, constants, gzipSync } from "node:zlib";
import { defineConfig, type Plugin } from "vite";

const require = createRequire(import.meta.url);

function redocBundle(): Plugin {
  return {
    name: "rehab-redoc-bundle",
    apply: "build",
    generateBundle() {
      const file = require.resolve("redoc/bundles/redoc.standalone.js");
      // The bundle's only run-time fetch from the internet is its footer logo: use ours.
      const source = readFileSync(file, "utf8").replaceAll("https://cdn.redoc.ly/redoc/logo-mini.svg", "/favicon.svg");
      this.emitFile({ type: "asset", fileName: "redoc/redoc.standalone.js", source });
    },
  };
}

/** Swagger UI 5 (reads OpenAPI 3.1) into dist/swagger/, served at /docs/assets/ (offline). */
function swaggerBundle(): Plugin {
  return {
    name: "rehab-swagger-bundle",
    apply: "build",
    generateBundle() {
      for (const name of ["swagger-ui-bundle.js", "swagger-ui.css", "favicon-32x32.png"]) {
        const source = readFileSync(require.resolve(`swagger-ui-dist/${name}`));
        this.emitFile({ type: "asset", fileName: `swagger/${name}`, source });
      }
    },
  };
}

/** Files worth compressing: text (a PNG or a font is compressed already). */
const TEXT = /\.(js|mjs|css|html|svg|json|map|txt)$/;
/** Below this many bytes the headers outweigh what compression saves. */
const SMALLEST = 1024;

/** Above this many bytes (the API documentation's bundles, 1-2 MB) Brotli quality 9: 11
 * takes seconds for them and saves 2-8 % more. */
const LARGE = 512 * 1024;

/** Each text file the build writes, gzip (level 9) and Brotli (quality 11, or 9 for a
 * large file) beside it, both from Node's own zlib (no dependency); a variant not at least
 * 10 % smaller is not kept. */
function precompress(): Plugin {
  return {
    name: "rehab-precompress",
    apply: "build",
    writeBundle(options, bundle) {
      const dir = options.dir ?? "dist";
      for (const fileName of Object.keys(bundle)) {
        if (!TEXT.test(fileName)) continue;
        const path = join(dir, fileName);
        const raw = readFileSync(path);
        if (raw.length < SMALLEST) continue;
        const variants: [string, Buffer][] = [
          [".gz", gzipSync(raw, { level: 9 })],
          [".br", brotliCompressSync(raw, { params: { [constants.BROTLI_PARAM_QUALITY]: raw.length > LARGE ? 9 : 11, [constants.BROTLI_PARAM_MODE]: constants.BROTLI_MODE_TEXT, [constants.BROTLI_PARAM_SIZE_HINT]: raw.length } })],
        ];
        for (const [suffix, packed] of variants) if (packed.length < raw.length * 0.9) writeFileSync(path + suffix, packed);
      }
    },
  };
}

export default defineConfig({
  plugins: [redocBundle(), swaggerBundle(), precompress()],
  oxc: { jsx: { runtime: "automatic", importSource: "preact" } },
  build: { outDir: "dist", emptyOutDir: true, sourcemap: false, target: "es2020", chunkSizeWarningLimit: 2000 },
  server: { proxy: { "/api": "http://127.0.0.1:8000", "/viewer": "http://127.0.0.1:8000" } },
});
