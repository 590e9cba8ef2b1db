#!/bin/bash
# The GPU session of issue 42, one device call per mode, results under $OUT:
#   cli:  rrjax sweep (this folder's sweep.yaml) and rrjax tune --quick at 1024 plants, from a
#         reference cache filled on a CPU machine with CasADi, and the one-line error with an
#         empty cache;
#   tick: benchmarks/tick_profile.py at batch 4096 for FBGA unroll factors $UNROLLS;
#   loop: benchmarks/closed_loop.py, 30 s of driving (4500 ticks) for one car, 4096 and 65536,
#         Pure Pursuit and the clothoid tracker;
#   car:  benchmarks/one_car.py, one car as rrjax simulate runs it, on the GPU and where
#         --device auto puts it.
#   floor: the tick's wall time against the batch (tick_profile.py, FBGA unrolled by $KU, default
#         10, batches $BATCHES): flat where the tick is latency-bound (each car's FBGA is a
#         chain of 2 x 41 dependent node steps), rising where the GPU's throughput binds;
#   diag: where the 4096-car tick goes: tick_profile.py with FBGA unrolled fully (41; the HLO
#         written to $OUT, gzipped), the floor at batches 64 4096 65536 (unroll 10) and
#         unroll 10 with numerics.once as the identity (--no-once);
#   graphs: the tick's kernels launched as CUDA graphs (XLA command buffers), batch 4096: unroll
#         10 with and without command buffers of fusions, and unroll 41 with the whole tick
#         loop as one command buffer (WHILE, CONDITIONAL);
#   cmp:  the committed tree in .gpurun/base (git archive HEAD | tar -x -C .gpurun/base)
#         against the working tree: wall ms per tick and launches per tick (thunks.py, from
#         the compiled HLO) at batch 4096, FBGA unrolled by 10; then the working tree with
#         FBGA unrolled fully (carry .gpurun and benchmarks/data);
#   knobs: why one car is slow on the GPU host's CPU (its cores, JAX_PLATFORMS=cpu, two cores),
#         and the 4096 x 30 s loop with the scan unrolled (tick_unroll) and with command
#         buffers over whole while loops (XLA_FLAGS), FBGA unrolled by $KU (default 10).
# Fill the cache first, on the CPU machine (REFS defaults to .gpurun/refs, carried):
#   RRJAX_REFERENCE_CACHE=$PWD/.gpurun/refs rrjax sweep benchmarks/gpu/sweep.yaml --out /tmp/s
#   RRJAX_REFERENCE_CACHE=$PWD/.gpurun/refs rrjax tune --track B --quick --steering kinematic \
#       --params ggv,lookahead --baselines none --batch 16 --out /tmp/t
# then: device run "bash benchmarks/gpu/run.sh cli", carry [".gpurun", "benchmarks/data"].
export PYTHONUNBUFFERED=1 PYTHONPATH=$PWD:$PWD/export
T0=$(date +%s)
if [ "$1" = cli ]; then
nvidia-smi -L; python -c "import jax;print('jax', jax.__version__, jax.devices())"
echo "=== sweep, empty cache (expect one line)"
mkdir -p /tmp/empty; RRJAX_REFERENCE_CACHE=/tmp/empty timeout 120 python -m rrjax.cli sweep benchmarks/gpu/sweep.yaml --out /tmp/sw2 2>&1 | tail -5; echo "rc=${PIPESTATUS[0]}"
echo "=== sweep from the CPU's cache"
JAX_LOG_COMPILES=1 RRJAX_REFERENCE_CACHE=${REFS:-$PWD/.gpurun/refs} timeout ${SWEEP_S:-300} python -m rrjax.cli sweep benchmarks/gpu/sweep.yaml --out /tmp/sw > $OUT/sweep.log 2>&1; echo "rc=$?"
grep -E "Finished XLA compilation|Finished tracing" $OUT/sweep.log | sed -E 's/.*(Finished [a-zA-Z ]+) of (.{0,60}).* in ([0-9.]+) sec.*/\1 \2 \3 s/' | sort -t' ' -k1,1 | tail -8; grep -v -E "Finished|^\s*\[" $OUT/sweep.log | tail -12
cp /tmp/sw/summary.md $OUT/sweep_summary.md 2>/dev/null
echo "elapsed $(( $(date +%s) - T0 )) s"
echo "=== tune --quick, 1024 plants"
RRJAX_REFERENCE_CACHE=${REFS:-$PWD/.gpurun/refs} timeout ${TUNE_S:-300} python -m rrjax.cli tune --track B --quick --steering kinematic --params ggv,lookahead --baselines none --batch 1024 --out /tmp/tn 2>&1 | grep -v "^\s*\[" | head -8
python -c "import json;print(json.load(open('/tmp/tn/tune.json'))['tuning'])"; cp /tmp/tn/tune.json $OUT/ 2>/dev/null
echo "elapsed $(( $(date +%s) - T0 )) s"
fi
if [ "$1" = tick ]; then
for u in ${UNROLLS:-1 5 40}; do
  echo "=== tick_profile unroll $u"
  timeout 170 python benchmarks/tick_profile.py --batch 4096 --ticks 30 --unroll $u --reps 2 --wall-reps 5 --top 5 2>&1 | grep -v Warn > $OUT/tick_u$u.txt; tail -22 $OUT/tick_u$u.txt
  echo "elapsed $(( $(date +%s) - T0 )) s"
done
fi
if [ "$1" = loop ]; then
nvidia-smi -L
for c in pp cl; do
  echo "=== closed_loop $c, 4500 ticks"
  timeout 250 python benchmarks/closed_loop.py --controller $c --batches 1,4096,65536 --ticks 4500 --reps 2 2>&1 | grep -v Warn > $OUT/loop_$c.txt; tail -14 $OUT/loop_$c.txt
  echo "elapsed $(( $(date +%s) - T0 )) s"
done
fi
if [ "$1" = car ]; then
nvidia-smi -L
timeout 200 python benchmarks/one_car.py 2>&1 | grep -v Warn | tee $OUT/one_car.txt | tail -6
echo "elapsed $(( $(date +%s) - T0 )) s"
fi
if [ "$1" = knobs ]; then
nvidia-smi -L; nproc; lscpu | grep -E "Model name|^CPU\(s\)|Thread|MHz" | head -5
echo "=== one car: default, JAX_PLATFORMS=cpu, JAX_PLATFORMS=cpu on 2 cores"
timeout 150 python benchmarks/one_car.py --reps 2 2>&1 | grep -v Warn | tail -4
JAX_PLATFORMS=cpu timeout 100 python benchmarks/one_car.py --reps 2 2>&1 | grep -v Warn | tail -3
JAX_PLATFORMS=cpu taskset -c 0,1 timeout 100 python benchmarks/one_car.py --reps 2 2>&1 | grep -v Warn | tail -3
echo "elapsed $(( $(date +%s) - T0 )) s"
for tu in ${TICK_UNROLLS:-1 4}; do
  echo "=== closed loop 4096 x 4500, FBGA unroll ${KU:-10}, tick_unroll $tu"
  timeout 200 python benchmarks/closed_loop.py --batches 4096 --ticks 4500 --replan 1 --reps 2 --unroll ${KU:-10} --tick-unroll $tu --no-one-car 2>&1 | grep -E "^\||rror" | tail -3
  echo "elapsed $(( $(date +%s) - T0 )) s"
done
echo "=== the same, tick_unroll 1, command buffers over while loops"
XLA_FLAGS="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL" timeout 200 python benchmarks/closed_loop.py --batches 4096 --ticks 4500 --replan 1 --reps 2 --unroll ${KU:-10} --no-one-car 2>&1 | grep -E "^\||rror" | tail -3
echo "elapsed $(( $(date +%s) - T0 )) s"
fi
if [ "$1" = floor ]; then
nvidia-smi -L
for b in ${BATCHES:-64 512 4096 32768}; do
  echo "=== tick_profile batch $b, FBGA unroll ${KU:-10}"
  timeout 150 python benchmarks/tick_profile.py --batch $b --ticks 30 --unroll ${KU:-10} --reps 2 --wall-reps 5 --top 3 2>&1 | grep -v Warn > $OUT/floor_b$b.txt; tail -8 $OUT/floor_b$b.txt
  echo "elapsed $(( $(date +%s) - T0 )) s"
done
fi
if [ "$1" = diag ]; then
nvidia-smi -L
echo "=== tick_profile batch 4096, FBGA unrolled fully"
timeout 280 python benchmarks/tick_profile.py --batch 4096 --ticks 30 --unroll 41 --reps 2 --wall-reps 5 --top 25 --dump-hlo /tmp/u41.hlo 2>&1 | grep -v Warn > $OUT/tick_u41.txt; tail -48 $OUT/tick_u41.txt
gzip -c /tmp/u41.hlo > $OUT/u41_b4096.hlo.gz
echo "elapsed $(( $(date +%s) - T0 )) s"
BATCHES="64 4096 65536" KU=10 bash $0 floor
echo "=== tick_profile batch 4096, unroll 10, numerics.once the identity"
timeout 120 python benchmarks/tick_profile.py --batch 4096 --ticks 30 --unroll 10 --reps 2 --wall-reps 5 --top 3 --no-once 2>&1 | grep -v Warn > $OUT/tick_noonce.txt; tail -16 $OUT/tick_noonce.txt
echo "elapsed $(( $(date +%s) - T0 )) s"
fi
if [ "$1" = graphs ]; then
nvidia-smi -L
CB="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL --xla_gpu_graph_min_graph_size=2"
CBW="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,WHILE,CONDITIONAL --xla_gpu_graph_min_graph_size=1"
for v in "10|" "10|$CB" "41|$CBW"; do
  u=${v%%|*}; f=${v#*|}
  echo "=== batch 4096, FBGA unroll $u, XLA_FLAGS='$f'"
  XLA_FLAGS="$f" timeout 250 python benchmarks/tick_profile.py --batch 4096 --ticks 30 --unroll $u --reps 1 --wall-reps 5 --top 3 2>&1 | grep -v Warn | tail -4
  echo "elapsed $(( $(date +%s) - T0 )) s"
done
fi
if [ "$1" = cmp ]; then
nvidia-smi -L
R=$PWD
for v in "base|$R/.gpurun/base|10" "new|$R|10" "new|$R|41"; do
  IFS='|' read name root u <<< "$v"
  echo "=== $name, batch 4096, FBGA unroll $u"
  PYTHONPATH=$root:$root/export timeout 260 python $root/benchmarks/tick_profile.py --batch 4096 --ticks 30 --unroll $u --reps 1 --wall-reps 9 --top 3 --dump-hlo /tmp/$name$u.hlo 2>&1 | grep -v Warn | tail -3
  python $R/benchmarks/gpu/thunks.py /tmp/$name$u.hlo; gzip -c /tmp/$name$u.hlo > $OUT/$name$u.hlo.gz
  echo "elapsed $(( $(date +%s) - T0 )) s"
done
fi
