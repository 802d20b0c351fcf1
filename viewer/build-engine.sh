#!/usr/bin/env bash
# Builds the engine's WebAssembly package for the viewer page: the library for
# wasm32-unknown-unknown as a cdylib, bound with wasm-bindgen into viewer/pkg (duethoi.js,
# duethoi_bg.wasm), and links the shipped weights beside the page (viewer/weights -> ../weights).
# Then serve viewer/ with any static server and open the page with ?engine, e.g.
#   python3 -m http.server --directory viewer 8000    # http://127.0.0.1:8000/?engine
# Needs: rustup target add wasm32-unknown-unknown; cargo install wasm-bindgen-cli --version
# 0.2.130 (the wasm-bindgen of Cargo.lock); npm ci --prefix viewer (three.js). docs/browser.md.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo rustc --lib --crate-type cdylib --release --target wasm32-unknown-unknown --target-dir target/web
wasm-bindgen --target web --no-typescript --out-name duethoi --out-dir viewer/pkg \
    target/web/wasm32-unknown-unknown/release/duethoi.wasm
ln -sfn ../weights viewer/weights
echo "built viewer/pkg; serve viewer/ (python3 -m http.server --directory viewer 8000) and open http://127.0.0.1:8000/?engine"
