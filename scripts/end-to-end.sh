#!/bin/bash
# The whole chain on one scene at large resolutions: voxelise, build the three structures, then trace and
# simulate every ray type at W = 16, 32, 64, each stage a fresh process whose wall time and peak resident set
# (GNU time's %M) go to OUT/stages.tsv.  Stages already done in OUT are skipped, so a killed run resumes.
#
#   scripts/end-to-end.sh OUT [RES ...]        (default RES: 4096 8192)
#
# Environment: SCENE (default conference), SCENES (folder of the scene meshes, default ../shared/scenes),
# PYTHON (default python), WIDTH x HEIGHT of primary and shadow frames (default 1280 x 720), SOFT_WIDTH x
# SOFT_HEIGHT and SPP of soft-shadow and AO frames (default 640 x 360, 4 samples: a many-sample frame of the
# reference study's size takes hours per frame on two cores at 8192).
set -euo pipefail
out=${1:?usage: scripts/end-to-end.sh OUT [RES ...]}
shift
if [ $# -eq 0 ]; then resolutions=(4096 8192); else resolutions=("$@"); fi
scene=${SCENE:-conference}
scenes=${SCENES:-../shared/scenes}
py=${PYTHON:-python}
name=${scene##*:}
command -v /usr/bin/time > /dev/null || { echo "end-to-end.sh: needs GNU time (/usr/bin/time)" >&2; exit 2; }
mkdir -p "$out"
stages="$out/stages.tsv"
[ -f "$stages" ] || printf 'stage\tseconds\tpeak_rss_kib\n' > "$stages"

stage() {  # stage LABEL RESULT COMMAND...: run COMMAND unless RESULT exists (written last); log time and memory
    local label=$1 result=$2
    shift 2
    [ -e "$result" ] && return 0
    /usr/bin/time -f "$label\t%e\t%M" -a -o "$stages" "$@" >> "$out/log.txt" 2>&1 \
        || { echo "end-to-end.sh: $label failed, see $out/log.txt" >&2; exit 1; }
}

for res in "${resolutions[@]}"; do
    voxels="$out/$name-$res.parquet"
    stage "voxelize $res" "$voxels" "$py" -m experiments.cli voxelize "$scene" --scenes "$scenes" --res "$res" \
        -o "$voxels"
    for structure in octree bvh kd; do
        stage "build $res $structure" "$out/$name-$res-$structure.parquet" "$py" -m experiments.cli build \
            --structure "$structure" -o "$out/$name-$res-$structure.parquet" "$voxels"
    done
    for structure in octree bvh kd; do
        for rays in primary shadow soft ao; do
            frame=(--width "${WIDTH:-1280}" --height "${HEIGHT:-720}")
            case $rays in soft|ao) frame=(--width "${SOFT_WIDTH:-640}" --height "${SOFT_HEIGHT:-360}" \
                                          --spp "${SPP:-4}") ;; esac
            stage "simulate $res $structure $rays ${frame[*]}" "$out/sim-$res-$structure-$rays/summary" \
                "$py" -m experiments.cli simulate "$out/$name-$res-$structure.parquet" --scene "$scene" \
                --scenes "$scenes" --rays "$rays" "${frame[@]}" --simd 16 --simd 32 --simd 64 --quiet \
                -o "$out/sim-$res-$structure-$rays"
        done
    done
done
column -t -s $'\t' "$stages"
