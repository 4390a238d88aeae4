#!/usr/bin/env bash
# scripts/need_space.sh DIR MIB WHAT: fails at once, naming WHAT and the sizes, when the
# filesystem that holds DIR (or its nearest existing parent) has less than MIB MiB free, so
# that a long install stops before it starts instead of inside pip with "No space left on
# device". `make venv` runs it before installing models[dev] (torch and its nvidia packages:
# about 6.1 GB of venv, and pip unpacks wheels beside it).
set -euo pipefail
if [ $# -ne 3 ] || ! [[ $2 =~ ^[0-9]+$ ]]; then
  echo "usage: scripts/need_space.sh DIR MIB WHAT" >&2
  exit 2
fi
dir=$1 need=$2 what=$3
probe=$dir
while [ ! -e "$probe" ]; do
  probe=$(dirname "$probe")
done
free_kib=$(df -Pk "$probe" | awk 'NR == 2 {print $4}')
if ! [[ $free_kib =~ ^[0-9]+$ ]]; then
  echo "cu: cannot read the free space of $probe from df; going on" >&2
  exit 0
fi
free=$((free_kib / 1024))
if [ "$free" -lt "$need" ]; then
  echo "cu: $what needs about $need MiB free where $dir goes; $probe's filesystem has $free MiB: free some space (or set VENV to another place), then rerun" >&2
  exit 2
fi
