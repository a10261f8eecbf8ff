#!/bin/bash
# Study (f): the seven one-disturbance sweeps of studies/f_field_disturbances.toml, into runs/.
#   bash studies/f_field_disturbances.sh [runs] [--set samples=N ...]
set -euo pipefail
out=${1:-runs}; shift || true
cfg=$(dirname "$0")/f_field_disturbances.toml
G0='disturbance.measurement_sigma=[0,0,0]'
mkdir -p "$out"
run() { local name=$1; shift; /usr/bin/time -f "$name: %e s wall" dubins-jax sweep "$cfg" "$@" --out "$out/f_$name.h5" --no-progress; }
run measurement "$@"
run speed --grid "$G0" --grid disturbance.speed_bias=-0.2,0,0.2,0.4 "$@"
run turn_radius --grid "$G0" --grid disturbance.turn_radius_bias=0,0.1,0.25 "$@"
run delay --grid "$G0" --grid disturbance.actuator_delay=0,5,20 "$@"
run lag --grid "$G0" --grid disturbance.actuator_tau=0,0.25,0.5,1 "$@"
run wind --grid "$G0" --grid 'disturbance.wind.sigma=[0,0],[0.1,0.1],[0.25,0.25]' "$@"
run gusts --grid "$G0" --grid 'disturbance.wind.gust_sigma=[0,0],[0.1,0.1],[0.25,0.25]' "$@"
