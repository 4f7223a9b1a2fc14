#!/bin/bash
# Re-renders the committed PNGs under experiments/ from their committed CSV / JSON.
set -euo pipefail
C=target/release/ceer
for s in 1 2 3; do
  $C plot curves --csv experiments/pendulum/seed$s/metrics.csv --out experiments/pendulum/seed$s/curve.png \
    --label "pendulum, seed $s" --title "Pendulum swing-up, PPO seed $s: mean episode return" \
    --reference -200 --reference-label "target −200"
  $C plot curves --csv experiments/pendulum/fused/seed$s/metrics.csv --out experiments/pendulum/fused/seed$s/curve.png \
    --label "pendulum, seed $s" --title "Pendulum swing-up, PPO (fused update) seed $s: mean episode return" \
    --reference -200 --reference-label "target −200"
done
$C plot curves --csv experiments/pendulum/seed1/metrics.csv --csv experiments/pendulum/seed2/metrics.csv \
  --csv experiments/pendulum/seed3/metrics.csv --label "seed 1" --label "seed 2" --label "seed 3" \
  --out experiments/pendulum/curves_seeds1-3.png --title "Pendulum swing-up, PPO seeds 1–3: mean episode return" \
  --reference -200 --reference-label "target −200"
for s in 1 2 3 4 5; do
  $C plot curves --csv experiments/cartpole/seed$s/metrics.csv --out experiments/cartpole/seed$s/curve.png \
    --label "cart-pole, seed $s" --title "Cart-pole, PPO seed $s: mean episode return" \
    --reference 500 --reference-label "maximum 500 (balanced all episode)"
done
for p in teacher finetune; do
  $C plot curves --csv experiments/stage1/run/${p}_metrics.csv --out experiments/stage1/run/${p}_curve.png \
    --label "$p" --title "Stage 1 $p (G1 PPO): mean episode return"
done
$C plot curves --csv experiments/stage1/session2-teacher1500/teacher_metrics.csv \
  --out experiments/stage1/session2-teacher1500/teacher_curve.png --label "teacher (1500 iterations)" \
  --title "Stage 1 teacher, session-2 1500-iteration run (G1 PPO): mean episode return"
$C plot stiffness --json experiments/stage1/eval/student_report.json --out experiments/stage1/eval/stiffness_student.png
$C plot stiffness --json experiments/stage1/eval/pd_report.json --out experiments/stage1/eval/stiffness_pd_only.png
$C plot stiffness --json experiments/stage1/eval_finetuned/backbone.json --key student \
  --out experiments/stage1/eval_finetuned/stiffness_student.png
