#!/usr/bin/env bash
# Opt-in mutation testing (cosmic-ray) of the modules whose numbers users report. Not part of CI's
# default run: each mutant is one pytest process over that module's own test files, several
# seconds each, so a full run takes hours; name targets to run a few.
#
#   bash bench/mutation.sh                      # list the targets
#   bash bench/mutation.sh align stats          # run two targets (MUTATION_LIMIT_S caps the total)
#   bash bench/mutation.sh all                  # every target
#   MUTATION_SAMPLE=25 bash bench/mutation.sh stats   # 25 mutants drawn at random (seeded)
#   MUTATION_COUNT_ONLY=1 bash bench/mutation.sh all  # how many mutants each target has
#
# Mutants run in a mirror of the source under $MUTATION_DIR (evproc/ with kernels/, pipelines/,
# cluster/ placed inside it, first on PYTHONPATH), so the worktree is never edited and an
# interrupted run leaves nothing mutated behind. Needs cosmic-ray importable by $PYTHON (default
# .venv/bin/python; the `bench` extra, or a --system-site-packages venv over a python that has it).
# Output: $MUTATION_DIR/<target>.txt (cr-report with the surviving mutants' diffs) and one
# summary line per target on stdout. Record survivors, killed or justified, in bench/RESULTS.md.
set -euo pipefail

ROOT=$(cd "$(dirname "$0")/.." && pwd)
PY=${PYTHON:-$ROOT/.venv/bin/python}
# cosmic-ray's tools run as modules of $PY (not as scripts beside it): a venv made with
# --system-site-packages imports a cosmic-ray installed outside it but has no scripts of its own.
CR=("$PY" -m cosmic_ray.cli)
CR_REPORT=("$PY" -m cosmic_ray.tools.report)
CR_FILTER_OPS=("$PY" -m cosmic_ray.tools.filters.operators_filter)
CR_FILTER_LINES=("$PY" -m cosmic_ray.tools.filters.line_filter)
WORK=${MUTATION_DIR:-/tmp/evproc-mutation}
LIMIT_S=${MUTATION_LIMIT_S:-900}
PER_MUTANT_S=${MUTATION_TIMEOUT_S:-180}

# target | module (mirror path) | test files (pytest args) | function names (empty: whole module)
TARGETS='
align|evproc/kernels/align.py|tests/kernels/test_align.py|
stats|evproc/eval/stats.py|tests/eval/test_stats.py|
nmea-checksum|evproc/gt/nmea_scan.py|tests/gt/test_nmea_checksum.py tests/gt/test_nmea.py|_hex_value find_sentences
clock-offset|evproc/eval/offset.py|tests/eval/test_offset_3d.py|
triangulation|evproc/kernels/triangulation.py|tests/geometry/test_ring_tri.py tests/pipelines/test_stereo.py -k triangulat|
timealign|evproc/gt/timealign.py|tests/gt/test_timealign.py|
evaluate-align|evproc/eval/align.py|tests/eval/test_align_parity.py tests/eval/test_evaluate.py|
evt3-time|evproc/io/_evt3_kernel.py|tests/io/test_evt3.py tests/io/test_evt3_split.py tests/io/test_evt3_in_place.py|
evt2-time|evproc/io/evt2.py|tests/io/test_evt2.py|
dat-time|evproc/io/dat.py|tests/io/test_dat.py|
store-index|evproc/store/reader.py|tests/store/test_store.py tests/store/test_direct_read.py|
p3p|evproc/kernels/p3p.py|tests/geometry/test_p3p_pnp.py|
pnp|evproc/kernels/pnp.py|tests/geometry/test_p3p_pnp.py|
so3|evproc/kernels/so3.py|tests/kernels/test_so3.py tests/geometry/test_ring_tri.py|
ring-conic|evproc/kernels/ring_conic.py|tests/geometry/test_ring_tri.py|
components|evproc/kernels/components.py|tests/kernels/test_components.py|
frequency|evproc/kernels/frequency.py|tests/kernels/test_frequency.py|
'

if [ $# -eq 0 ]; then
    echo "targets (name | module | tests | functions):"
    echo "$TARGETS" | sed '/^$/d; s/^/  /'
    exit 0
fi
names=("$@")
[ "${names[0]}" = all ] && mapfile -t names < <(echo "$TARGETS" | sed '/^$/d' | cut -d'|' -f1)
"$PY" -c "import cosmic_ray" 2>/dev/null \
    || { echo "mutation.sh: $PY cannot import cosmic_ray (pip install -e '.[bench]', or PYTHON=...)" >&2; exit 2; }

# One mutant per operator site, the nearest wrong one (a + b -> a - b, a < b -> a <= b, ...):
# the other replacements of the same site are almost always killed when the nearest one is, and
# left in they multiply the run time by five. Left out too: the variable and decorator operators
# (hundreds of mutants, mostly import-time errors).
EXCLUDE='"core/ReplaceBinaryOperator_(?!(Add_Sub|Sub_Add|Mul_Div|Div_Mul|FloorDiv_Div|Mod_FloorDiv|Pow_Mul|BitXor_BitOr|BitOr_BitAnd|BitAnd_BitOr|LShift_RShift|RShift_LShift)$)",
  "core/ReplaceComparisonOperator_(?!(Lt_LtE|LtE_Lt|Gt_GtE|GtE_Gt|Eq_NotEq|NotEq_Eq|Is_IsNot|IsNot_Is|In_NotIn|NotIn_In)$)",
  "core/ReplaceUnaryOperator_.*_(UAdd|Invert)$",
  "core/VariableInserter", "core/VariableReplacer", "core/RemoveDecorator"'

mirror() {
    rm -rf "$WORK/src" && mkdir -p "$WORK/src"
    cp -r "$ROOT/evproc" "$ROOT/tests" "$ROOT/pyproject.toml" "$WORK/src/"
    for p in kernels pipelines cluster; do cp -r "$ROOT/$p" "$WORK/src/evproc/$p"; done
    find "$WORK/src" -name __pycache__ -prune -exec rm -rf {} +
}

start=$(date +%s)
for name in "${names[@]}"; do
    line=$(echo "$TARGETS" | grep "^$name|" || true)
    [ -n "$line" ] || { echo "mutation.sh: unknown target '$name' (run without arguments for the list)" >&2; exit 2; }
    IFS='|' read -r _ module tests funcs <<<"$line"
    left=$((LIMIT_S - ($(date +%s) - start)))
    if [ "$left" -le 30 ]; then echo "$name: not run (MUTATION_LIMIT_S=$LIMIT_S spent)"; continue; fi
    mirror
    cd "$WORK/src"
    export PYTHONPATH="$WORK/src"
    "$PY" -c "import evproc.kernels, sys; sys.exit(not evproc.kernels.__file__.startswith('$WORK/src/'))" \
        || { echo "mutation.sh: the mirror does not shadow the installed evproc" >&2; exit 2; }
    lines=""
    if [ -n "$funcs" ]; then  # line ranges of the named functions, found by name (robust to edits)
        lines=$("$PY" - "$module" $funcs <<'EOF'
import ast, sys
tree = ast.parse(open(sys.argv[1]).read())
spans = {n.name: f"{n.lineno}-{n.end_lineno}" for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
missing = [f for f in sys.argv[2:] if f not in spans]
if missing:
    sys.exit(f"mutation.sh: {sys.argv[1]} has no function {', '.join(missing)}")
print(", ".join(f'"{spans[f]}"' for f in sys.argv[2:]))
EOF
)
    fi
    cfg="$WORK/$name.toml" db="$WORK/$name.sqlite"
    cat >"$cfg" <<EOF
[cosmic-ray]
module-path = "$module"
timeout = $PER_MUTANT_S.0
excluded-modules = []
test-command = "$PY -m pytest -x -q -p no:cacheprovider $tests"

[cosmic-ray.distributor]
name = "local"

[cosmic-ray.filters.operators-filter]
exclude-operators = [$EXCLUDE]

[cosmic-ray.filters.line-filter]
lines = { "$module" = [${lines:-\"1-100000\"}] }
EOF
    rm -f "$db"
    "${CR[@]}" init "$cfg" "$db" >/dev/null
    "${CR_FILTER_OPS[@]}" "$db" "$cfg"
    "${CR_FILTER_LINES[@]}" --config "$cfg" "$db"
    # MUTATION_SAMPLE=N keeps N of the mutants, drawn with a fixed seed (the others are skipped).
    "$PY" - "$db" "${MUTATION_SAMPLE:-0}" "$name" <<'EOF'
import random, sys
from cosmic_ray.work_db import use_db
from cosmic_ray.work_item import WorkResult, WorkerOutcome
with use_db(sys.argv[1]) as db:
    # Ordered by what each mutant is (cosmic-ray's job ids are fresh random uuids at every init),
    # so the same MUTATION_SAMPLE draws the same mutants of an unchanged module on every run.
    key = lambda item: [(str(m.module_path), m.operator_name, m.occurrence) for m in item.mutations]
    jobs = [item.job_id for item in sorted(db.pending_work_items, key=key)]
    keep = int(sys.argv[2]) or len(jobs)
    random.Random(20).shuffle(jobs)
    if keep < len(jobs):
        db.set_multiple_results(jobs[keep:], WorkResult(output="sampled out", worker_outcome=WorkerOutcome.SKIPPED))
    print(f"{sys.argv[3]}: {min(keep, len(jobs))} of {len(jobs)} mutants to run")
EOF
    [ -z "${MUTATION_COUNT_ONLY:-}" ] || { cd "$ROOT"; continue; }
    if ! timeout "$PER_MUTANT_S" "${CR[@]}" baseline "$cfg" >/dev/null 2>&1; then
        echo "mutation.sh: $name: the tests fail on the unmutated source ($tests)" >&2; exit 1
    fi
    left=$((LIMIT_S - ($(date +%s) - start)))
    if [ "$left" -gt 0 ]; then
        timeout "$left" "${CR[@]}" exec "$cfg" "$db" || echo "$name: stopped at the time limit (MUTATION_LIMIT_S=$LIMIT_S)"
    else
        echo "$name: no time left for mutants after the baseline (MUTATION_LIMIT_S=$LIMIT_S)"
    fi
    "${CR_REPORT[@]}" --show-diff --surviving-only "$db" >"$WORK/$name.txt" || true
    echo "$name: $(tail -n 3 "$WORK/$name.txt" | tr '\n' ' ')  -> $WORK/$name.txt"
    cd "$ROOT"
done
