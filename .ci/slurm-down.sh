#!/bin/bash
# Stop what slurm-up.sh started, by PID, in reverse order. Idempotent: nothing running is fine.
command -v squeue >/dev/null 2>&1 && [ -s /run/slurm/slurmctld.pid ] && \
  kill -0 "$(cat /run/slurm/slurmctld.pid)" 2>/dev/null && {
  ids=$(squeue -h -o %i 2>/dev/null || true)
  [ -n "$ids" ] && scancel --full $ids 2>/dev/null || true
  for i in $(seq 50); do [ -z "$(squeue -h 2>/dev/null)" ] && break; sleep 0.2; done
}
for f in /run/slurm/slurmd.pid /run/slurm/slurmctld.pid /run/slurm/slurmdbd.pid /run/mysqld/mysqld.pid /run/munge/munged.pid; do
  [ -s "$f" ] || continue
  p=$(cat "$f"); kill "$p" 2>/dev/null || { rm -f "$f"; continue; }
  for i in $(seq 100); do kill -0 "$p" 2>/dev/null || break; sleep 0.1; done
  kill -0 "$p" 2>/dev/null && kill -9 "$p"
  rm -f "$f"
  echo "stopped $f ($p)"
done
exit 0
