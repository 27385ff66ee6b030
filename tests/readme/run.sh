#!/usr/bin/env bash
# The README's commands on a clone of the repository with nothing beside it. Every command in the
# README's ```sh blocks is either run here, in a temporary `git clone` of HEAD with SPIKETRACK_DATA
# pointing at a folder that does not exist (and no ../shared beside the clone), or listed below
# with the step that runs it; a command in neither list fails this test, so a new README command
# needs a line here. Also checked: README.md is at most 200 lines, its ```rust block is
# crate/spiketrack/examples/track.rs line for line from `use` on, its relative links exist, and
# the quick start's last frame is docs/quickstart.png (`REGENERATE=1 bash tests/readme/run.sh`
# rewrites the picture after a change of the default model's boxes).
# Builds share this checkout's target/ (CARGO_TARGET_DIR): only the workspace crates compile again.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$PWD
source tests/wasm/env.sh
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$root/target}"
# a fixed place under target/ (so repeated runs reuse the build instead of adding to it); the
# clone's ../shared would be target/readme/shared, which nothing makes
tmp=$root/target/readme
rm -rf "$tmp"
mkdir -p "$tmp"

# the README's commands, and the checks on its text
python3 - "$root" > "$tmp/commands" <<'EOF'
import os, re, sys
root = sys.argv[1]
text = open(os.path.join(root, "README.md")).read()
lines = text.split("\n")
assert len(lines) - 1 <= 200, f"README.md has {len(lines) - 1} lines (at most 200)"
blocks = re.findall(r"^```(\w*)\n(.*?)^```$", text, re.S | re.M)
rust = [b for lang, b in blocks if lang == "rust"]
assert len(rust) == 1, f"{len(rust)} rust blocks in README.md (expected the library example)"
example = open(os.path.join(root, "crate/spiketrack/examples/track.rs")).read()
body = example[example.index("\nuse ") + 1:]
assert rust[0] == body, "README's rust block differs from crate/spiketrack/examples/track.rs (from `use` on)"
for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
    if not re.match(r"[a-z]+:", target):
        assert os.path.exists(os.path.join(root, target)), f"README links to a missing {target}"
for lang, b in blocks:
    if lang == "sh":
        for cmd in re.sub(r"\\\n\s*", "", b).split("\n"):
            cmd = cmd.strip()
            if cmd and not cmd.startswith("#"):
                print(cmd)
EOF

# run here, in the clone, in this order
here=(
  "cargo run --release -p spiketrack-cli -- track crate/spiketrack/tests/fixtures/frames/OTB_Man --init 69,48,26,39 --overlay out/"
  "cargo run --release -p spiketrack-cli -- track crate/spiketrack/tests/fixtures/frames/OTB_Man --init 69,48,26,39 --json"
  "cargo run --release -p spiketrack --example track"
)
# run elsewhere (need ../shared, tools that .ci/run installs, or a browser)
declare -A elsewhere=(
  ["bash .ci/run"]="CI itself"
  ["bash tests/run_all.sh"]="CI itself (.ci/run ends with it)"
  ["bash web/build.sh && cargo run --release -p spiketrack-gateway -- --web web"]="tests/run_all.sh: bash web/build.sh, then tests/gateway/run.sh serves web/ with --web (page_csp.mjs, headless Chromium)"
)
while IFS= read -r cmd; do
  known=
  for h in "${here[@]}"; do [ "$cmd" = "$h" ] && known=1; done
  if [ -z "$known" ] && [ -z "${elsewhere[$cmd]+x}" ]; then
    echo "tests/readme/run.sh: the README command \`$cmd\` is run nowhere; add it here" >&2
    exit 1
  fi
done < "$tmp/commands"
for h in "${here[@]}"; do
  grep -qxF -- "$h" "$tmp/commands" || { echo "tests/readme/run.sh: \`$h\` is no longer in the README" >&2; exit 1; }
done

[ -z "$(git status --porcelain --untracked-files=no)" ] || echo "note: uncommitted changes are not in the clone (it is of HEAD)"
git clone -q "$root" "$tmp/repo"
trap 'rm -rf "$tmp"' EXIT
export SPIKETRACK_DATA="$tmp/no-data"
cd "$tmp/repo"
test ! -e ../shared
bash -c "${here[0]}" > "$tmp/track.out"
n=$(ls out/overlay_*.png | wc -l)
[ "$n" -eq 10 ] || { echo "quick start: $n overlay pictures, expected 10" >&2; exit 1; }
if ! cmp -s out/overlay_00009.png "$root/docs/quickstart.png"; then
  if [ "${REGENERATE:-}" = 1 ]; then
    cp out/overlay_00009.png "$root/docs/quickstart.png"
    echo "rewrote docs/quickstart.png"
  else
    echo "quick start: out/overlay_00009.png differs from docs/quickstart.png (REGENERATE=1 rewrites it)" >&2
    exit 1
  fi
fi
bash -c "${here[1]}" > "$tmp/track.json"
python3 - "$tmp/track.json" <<'EOF'
import json, sys
recs = [json.loads(l) for l in open(sys.argv[1])]
assert len(recs) == 10 and recs[0]["box"] == [69.0, 48.0, 26.0, 39.0], recs[:1]
assert all(r["phase"] in ("tracking", "holding") and r["energy_j"] > 0 for r in recs[1:])
EOF
bash -c "${here[2]}" > "$tmp/example.out"
python3 - "$tmp/example.out" <<'EOF'
import sys
lines = open(sys.argv[1]).read().splitlines()
assert len(lines) == 10, lines
assert lines[0].startswith("Initialising Some([69.0, 48.0, 26.0, 39.0])"), lines[0]
assert all(l.split()[0] in ("Tracking", "Holding") and l.endswith(" mJ") for l in lines[1:]), lines
EOF
echo "README: $(wc -l < "$root/README.md") lines; $(wc -l < "$tmp/commands") commands, ${#here[@]} run on a clone with no ../shared"
