// Vite builds the dashboard into web/dist (served by the FastAPI server at /); `npm run dev` proxies
// /api to a server started with `april serve` (APRIL_API, default http://127.0.0.1:8000).
import { defineConfig } from "vitest/config";

const api = process.env.APRIL_API ?? "http://127.0.0.1:8000";

export default defineConfig({
  base: "/",
  build: { outDir: "dist", emptyOutDir: true, target: "es2022", sourcemap: true },
  server: { proxy: { "/api": { target: api, changeOrigin: false } } },
  test: { environment: "node", include: ["test/**/*.test.ts"] },
});
