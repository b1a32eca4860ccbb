#!/bin/sh
# Writes the seed inputs of the cargo-fuzz targets into fuzz/seeds/<target>/ (not
# committed): a force CSV, a PNG/JPEG frame, an episode written by nti-data's writer
# and a tiny checkpoint saved by nti-policy, all produced by the crates themselves.
# The fuzzer grows them; `cargo +nightly fuzz cmin` minimises into fuzz/corpus/.
set -eu
cd "$(dirname "$0")/.."
rm -rf fuzz/seeds
NTI_FUZZ_SEEDS="$PWD/fuzz/seeds" cargo test --test fuzz_corpora -- --ignored --exact write_fuzz_seeds
ls -R fuzz/seeds
