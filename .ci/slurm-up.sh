#!/bin/bash
# Bring up a one-node Slurm cluster on localhost (Debian 12 packages), non-interactively, as root.
# Idempotent: daemons already running are left alone; a re-run after a hard kill starts them again.
# WITH_DBD=0 (default here): no accounting; .ci/sacct-shim/sacct answers submitit's sacct query
#   (put .ci/sacct-shim first on PATH for the submitting process; tests/test_slurm.py does).
# WITH_DBD=1: also MariaDB + slurmdbd, so that the real `sacct` works.
# Recipe and measurements: docs/cluster.md, "Testing against a one-node Slurm".
set -euo pipefail
WITH_DBD=${WITH_DBD:-0}
t0=$(date +%s%N); el() { local d=$(( $(date +%s%N) - t0 )); echo "$((d/1000000000)).$(( d/100000000 % 10 ))"; }
[ "$(id -u)" = 0 ] || { echo "slurm-up.sh: must run as root" >&2; exit 1; }
alive() { [ -s "$1" ] && kill -0 "$(cat "$1")" 2>/dev/null; }
export DEBIAN_FRONTEND=noninteractive
pkgs="slurmctld slurmd slurm-client munge"
[ "$WITH_DBD" = 1 ] && pkgs="$pkgs slurmdbd mariadb-server"
if ! dpkg -s $pkgs >/dev/null 2>&1; then
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends $pkgs >/dev/null
fi
echo "[$(el)s] packages installed"

NODE=$(hostname -s)
CPUS=$(nproc)
MEM=$(slurmd -C | sed -n 's/.*RealMemory=\([0-9]*\).*/\1/p')
mkdir -p /etc/slurm /var/spool/slurmctld /var/spool/slurmd /var/log/slurm /run/slurm
if [ "$WITH_DBD" = 1 ]; then ACCT=accounting_storage/slurmdbd; else ACCT=accounting_storage/none; fi
conf=$(mktemp)
cat > "$conf" <<CONF
ClusterName=ci
SlurmctldHost=localhost
SlurmUser=root
AuthType=auth/munge
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=/run/slurm/slurmctld.pid
SlurmdPidFile=/run/slurm/slurmd.pid
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
MpiDefault=none
ReturnToService=2
SchedulerType=sched/backfill
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=$ACCT
AccountingStorageHost=localhost
JobCompType=jobcomp/none
# one GPU (its gres.conf below): lets --gpus-per-node=1 jobs schedule, for the GPU batches'
# Slurm path under numba's CUDA simulator (tests/test_slurm.py)
GresTypes=gpu
MinJobAge=3600
EnforcePartLimits=ALL
KillWait=5
SlurmdTimeout=30
InactiveLimit=0
NodeName=$NODE NodeAddr=127.0.0.1 CPUs=$CPUS RealMemory=$MEM Gres=gpu:1 State=UNKNOWN
PartitionName=debug Nodes=$NODE Default=YES MaxTime=INFINITE State=UP
CONF
changed=0
if ! cmp -s "$conf" /etc/slurm/slurm.conf; then cp "$conf" /etc/slurm/slurm.conf; changed=1; fi
rm -f "$conf"
# the GPU's device file: /dev/null stands in (Slurm counts a gpu only with a File; nothing opens it)
gres_changed=0
if [ "$(cat /etc/slurm/gres.conf 2>/dev/null)" != "Name=gpu File=/dev/null" ]; then
  echo "Name=gpu File=/dev/null" > /etc/slurm/gres.conf; gres_changed=1
fi

# munge (the Debian postinst normally creates /etc/munge/munge.key)
if [ ! -s /etc/munge/munge.key ]; then
  mungekey --create --keyfile=/etc/munge/munge.key
  chown munge:munge /etc/munge/munge.key; chmod 400 /etc/munge/munge.key
fi
mkdir -p /run/munge && chown munge:munge /run/munge
if ! alive /run/munge/munged.pid; then
  rm -f /run/munge/munge.socket.2 /run/munge/munge.socket.2.lock
  su -s /bin/sh munge -c /usr/sbin/munged
fi
for i in $(seq 50); do [ -S /run/munge/munge.socket.2 ] && break; sleep 0.1; done
munge -n | unmunge >/dev/null
echo "[$(el)s] munged up"

if [ "$WITH_DBD" = 1 ]; then
  mkdir -p /run/mysqld && chown mysql:mysql /run/mysqld
  if ! alive /run/mysqld/mysqld.pid; then
    setsid /usr/sbin/mariadbd --user=mysql --skip-networking --pid-file=/run/mysqld/mysqld.pid \
        </dev/null >/var/log/slurm/mariadb.log 2>&1 &
  fi
  for i in $(seq 100); do mysqladmin ping >/dev/null 2>&1 && break; sleep 0.2; done
  mysql -e "CREATE DATABASE IF NOT EXISTS slurm_acct_db;
            CREATE USER IF NOT EXISTS 'slurm'@'localhost' IDENTIFIED BY 'slurm';
            GRANT ALL ON slurm_acct_db.* TO 'slurm'@'localhost';"
  cat > /etc/slurm/slurmdbd.conf <<CONF
AuthType=auth/munge
DbdHost=localhost
SlurmUser=root
PidFile=/run/slurm/slurmdbd.pid
LogFile=/var/log/slurm/slurmdbd.log
StorageType=accounting_storage/mysql
StorageHost=localhost
StorageUser=slurm
StoragePass=slurm
StorageLoc=slurm_acct_db
CONF
  chmod 600 /etc/slurm/slurmdbd.conf
  alive /run/slurm/slurmdbd.pid || slurmdbd        # daemonizes
  for i in $(seq 100); do sacctmgr -n show cluster >/dev/null 2>&1 && break; sleep 0.2; done
  sacctmgr -i -Q add cluster ci >/dev/null 2>&1 || true
  echo "[$(el)s] mariadb + slurmdbd up"
fi

if alive /run/slurm/slurmctld.pid && alive /run/slurm/slurmd.pid; then
  [ "$changed" = 1 ] && scontrol reconfigure
  if [ "$gres_changed" = 1 ]; then  # slurmd reads gres.conf only when it starts
    kill "$(cat /run/slurm/slurmd.pid)"; while alive /run/slurm/slurmd.pid; do sleep 0.2; done; slurmd
  fi
else
  alive /run/slurm/slurmctld.pid || slurmctld       # daemonizes
  alive /run/slurm/slurmd.pid || slurmd             # daemonizes
fi
state() { sinfo -h -N -o %T 2>/dev/null | head -1; }
for i in $(seq 150); do
  case "$(state)" in idle|mixed|allocated) break;; esac; sleep 0.2
done
sinfo
case "$(state)" in
  idle|mixed|allocated) ;;
  *) tail -20 /var/log/slurm/*.log; exit 1;;
esac
echo "[$(el)s] slurm cluster up"
