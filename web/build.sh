#!/usr/bin/env bash
# Builds the browser page's package: the library for wasm32-unknown-unknown as a cdylib, bound
# with wasm-bindgen into web/pkg (duethoi.js, duethoi_bg.wasm), and links the shipped weights
# beside the page (web/weights -> ../weights). Then serve web/ with any static server, e.g.
#   python3 -m http.server --directory web 8000    # and open http://127.0.0.1:8000/
# Needs: rustup target add wasm32-unknown-unknown; cargo install wasm-bindgen-cli --version
# 0.2.130 (the wasm-bindgen of Cargo.lock). docs/browser.md has the details.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo rustc --lib --crate-type cdylib --release --target wasm32-unknown-unknown --target-dir target/web
wasm-bindgen --target web --no-typescript --out-name duethoi --out-dir web/pkg \
    target/web/wasm32-unknown-unknown/release/duethoi.wasm
ln -sfn ../weights web/weights
echo "built web/pkg; serve web/ (python3 -m http.server --directory web 8000) and open http://127.0.0.1:8000/"
