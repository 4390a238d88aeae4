#!/usr/bin/env bash
# A bundle that is no longer committed under models/ (the default and at most two
# references stay; lite, lite8k, lite8k-real, lite8k-longreal and lite8k-longreal2 were removed), restored from
# the git history for the scripts that reproduce the runs which started from it:
#
#   models/scripts/removed_bundle.sh lite    # prints the directory, e.g. ~/.cache/cu/models/lite
#
# The files come from the parent of the commit that removed models/NAME (HEAD while that
# removal is not committed yet), into OUT (default $HOME/.cache/cu/models/NAME), once. (lite8k's
# torch/ is a link to ../lite/torch: restore lite beside it.)
set -euo pipefail
here=$(cd "$(dirname "$0")/../.." && pwd)
name=${1:?usage: removed_bundle.sh NAME (a bundle once committed as models/NAME)}
out=${OUT:-$HOME/.cache/cu/models/$name}
if [ ! -f "$out/model.json" ]; then
    gone=$(git -C "$here" log -1 --diff-filter=D --format=%H -- "models/$name/model.json")
    rev=${gone:+$gone^}
    rev=${rev:-HEAD}
    git -C "$here" cat-file -e "$rev:models/$name/model.json" 2>/dev/null || {
        echo "removed_bundle: no models/$name in the git history ($rev)" >&2
        exit 2
    }
    mkdir -p "$(dirname "$out")"
    tmp=$(mktemp -d "$out.XXXXXX")
    git -C "$here" archive "$rev" "models/$name" | tar -x -C "$tmp" --strip-components=2
    rm -rf "$out"
    mv "$tmp" "$out"
fi
echo "$out"
