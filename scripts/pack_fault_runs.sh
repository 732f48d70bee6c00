#!/usr/bin/env bash
# Pack a fault campaign's rows (DIR/runs/*.jsonl) into DEST, one xz archive per fault class
# (runs_<class>.tar.xz, every setting, level and cell of that class), each under 1 MB, with
# their checksums in DEST/SHA256SUMS. The classes are derg_ros.sim.faults.FAULT_LEVELS.
#
#   bash scripts/pack_fault_runs.sh DIR DEST
#
# Unpack (into a campaign directory, to resume or report):
#   (cd DEST && sha256sum -c SHA256SUMS) && for f in DEST/runs_*.tar.xz; do tar xJf "$f" -C DIR; done
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [ $# -ne 2 ]; then
    echo "usage: $0 DIR DEST (DIR holds runs/*.jsonl)" >&2
    exit 2
fi
dir="$(cd "$1" && pwd)"
mkdir -p "$2"
dest="$(cd "$2" && pwd)"
limit=1000000
python="${PYTHON:-$here/.venv/bin/python}"
[ -x "$python" ] || python=python3
if ! compgen -G "$dir/runs/*.jsonl" > /dev/null; then
    echo "$0: $dir/runs holds no .jsonl rows" >&2
    exit 2
fi
kinds="$(cd "$here" && PYTHONPATH="$here" "$python" -c \
    'from derg_ros.sim.faults import FAULT_LEVELS; print(*FAULT_LEVELS)')"
rm -f "$dest"/runs_*.tar.xz "$dest/SHA256SUMS"
packed=0
cd "$dir"
for kind in $kinds; do
    # A runs file is <setting>_<label>_<N_o>_<N_a>.jsonl and a label starts with its class;
    # no class name ends another's (checked: every file lands in exactly one archive).
    mapfile -t files < <(find runs -maxdepth 1 -name "*_${kind}_*.jsonl" | sort)
    [ ${#files[@]} -gt 0 ] || continue
    XZ_OPT=-9e tar --sort=name --owner=0 --group=0 --numeric-owner --mtime=@0 \
        -cJf "$dest/runs_${kind}.tar.xz" "${files[@]}"
    size=$(stat -c %s "$dest/runs_${kind}.tar.xz")
    if [ "$size" -ge "$limit" ]; then
        echo "$0: runs_${kind}.tar.xz is $size bytes, over $limit: split its class" >&2
        exit 1
    fi
    packed=$((packed + ${#files[@]}))
done
total=$(find runs -maxdepth 1 -name '*.jsonl' | wc -l)
if [ "$packed" -ne "$total" ]; then
    echo "$0: packed $packed files of $total: a file name matches no class, or two" >&2
    exit 1
fi
(cd "$dest" && sha256sum runs_*.tar.xz > SHA256SUMS)
echo "packed $total files into $(ls "$dest"/runs_*.tar.xz | wc -l) archives in $dest"
