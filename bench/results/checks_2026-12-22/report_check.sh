#!/bin/bash
# --report-only on a copy of each committed bench folder; results.md compared with the committed one.
cd /work/main
for d in $(ls bench/results/*/bench.yml | xargs -n1 dirname); do
  name=$(basename $d); rm -rf /tmp/rc/$name; mkdir -p /tmp/rc; cp -r $d /tmp/rc/$name
  # a copy beside the priors: the records name ../prior_* folders
  for p in bench/results/prior_*; do [ -e /tmp/rc/$(basename $p) ] || ln -s /work/main/$p /tmp/rc/$(basename $p); done
  start=$(date +%s)
  timeout 600 helios-sb3 bench --out /tmp/rc/$name --report-only > /tmp/rc/$name.log 2>&1; rc=$?
  if cmp -s $d/results.md /tmp/rc/$name/results.md; then same=identical; else same="differs ($(diff $d/results.md /tmp/rc/$name/results.md | grep -c '^[<>]') lines)"; fi
  echo "$name rc=$rc results.md $same $(( $(date +%s) - start )) s"
done
