#!/bin/bash
# The slot task (issue 15) from the skill library in checkpoints/skills_neighbour: expert demos
# (parallel, sequential; 1 object, 2 objects sides and mixed), ours and sequential trained on
# them into checkpoints/scheduler_slots, then 100 held-out layouts x 3 seeds of the experts and
# schedulers into results/issue15 (summarise: tandem slot-summary results/issue15).
set -x
cd "$(dirname "$0")/.."
T=.venv/bin/tandem; L=checkpoints/skills_neighbour; D=runs/slots/demos; O=results/issue15
mkdir -p $D $O runs/slots
run() { local out=$D/$1_$2obj${3:+_$3}; $T gen-demos --mode $1 --objects $2 ${3:+--layouts $3} --n $4 --skills $L --out $out.hdf5 > $out.log 2>&1; }
run parallel 2 sides 800 & run sequential 2 sides 800; wait
run parallel 2 mixed 800 & run sequential 2 mixed 800; wait
run parallel 1 "" 600 & run sequential 1 "" 600; wait
$T train-scheduler --data $D/parallel_1obj.hdf5 $D/parallel_2obj_sides.hdf5 $D/parallel_2obj_mixed.hdf5 --out runs/slots/scheduler/ours > runs/slots/train_ours.log 2>&1 &
$T train-scheduler --data $D/sequential_1obj.hdf5 $D/sequential_2obj_sides.hdf5 $D/sequential_2obj_mixed.hdf5 --out runs/slots/scheduler/sequential > runs/slots/train_sequential.log 2>&1
wait
for m in ours sequential; do rm -rf checkpoints/scheduler_slots/$m; cp -r runs/slots/scheduler/$m checkpoints/scheduler_slots/$m; rm -rf checkpoints/scheduler_slots/$m/resume; done
ev() { # method objects layouts
  local name=$1_$2obj${3:+_$3} ck=""
  case $1 in ours|sequential) ck="--checkpoint checkpoints/scheduler_slots/$1";; esac
  $T eval --method $1 --objects $2 ${3:+--layouts $3} --episodes 100 --seeds 3 --num-envs 50 --skills $L $ck --json $O/$name.json --records $O/${name}_records.jsonl > runs/slots/eval_$name.log 2>&1
  echo "$name rc=$?"
}
for task in "2 sides" "2 mixed" "1 "; do
  set -- $task
  ev expert $1 $2 & ev expert-sequential $1 $2; wait
  ev ours $1 $2 & ev sequential $1 $2; wait
done
echo pipeline done
