#!/usr/bin/env bash
# The study's runs across sessions (docs/study_depth.md, "Resuming the study").
#
# The runs go on in a git worktree at the study's fixed commit, so that editing this checkout
# never changes a running study; finished runs are copied back here and committed as they land,
# and the checkpoints of the runs under way are committed under results/in_progress/ at the end
# of a session, from which a fresh machine resumes them.
#
#   runs/sweeps/study_depth_session.sh resume [--no-start] [--autosave]
#                                                           # set up the worktree (if absent), start the sweep
#   runs/sweeps/study_depth_session.sh land                 # copy finished runs here (no commit)
#   runs/sweeps/study_depth_session.sh save [MESSAGE]       # land, copy in-flight checkpoints, commit
#   runs/sweeps/study_depth_session.sh autosave [MINUTES]   # save every MINUTES (default 25) while
#                                                           # the sweep runs, then once more
#
# A session can be cut off without warning: run autosave in the background beside the sweep
# (resume --autosave starts both), so that a cut-off loses at most MINUTES of the runs under way.
# save commits only the study's result paths, whatever else is staged in this checkout. Only the
# latest checkpoints are worth keeping, so an autosave amends its own previous commit while that
# is still the checkout's HEAD and landed nothing (each would otherwise add ~10 MB of
# superseded checkpoints and profiles to the history); a commit of anyone else, a landing, or
# a commit of an earlier autosave process is never amended, not even one made while the amend is
# under way (the branch moves by compare-and-swap).
#
# STUDY_WORKTREE (default: ../study beside this checkout) and STUDY_LOG (default:
# $STUDY_WORKTREE/sweep.log) override the places; STUDY_COMMIT, STUDY_SUB (default
# results/study_depth) and STUDY_SWEEPS run another study the same way from its own worktree
# (e.g. runs/sweeps/calibration_scan.toml into results/calibration_scan). The sweep and the autosave run at niceness
# STUDY_NICE (default 19): the study takes only the CPU that others on the machine leave idle.
set -euo pipefail

COMMIT=${STUDY_COMMIT:-3d8c576}
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
WT=${STUDY_WORKTREE:-$ROOT/../study}
case "$WT" in /*) ;; *) WT=$PWD/$WT ;; esac  # the jobs below run from inside it
LOG=${STUDY_LOG:-$WT/sweep.log}
SUB=${STUDY_SUB:-results/study_depth}
KEEP=results/in_progress/${SUB#results/}
# one queue in this order; the replicates' own (longest first, each case's seeds side by side)
# come after the 33 study runs, which are all finished, and the 20 d box's three seeds last
SWEEPS=${STUDY_SWEEPS:-"runs/sweeps/study_depth.toml runs/sweeps/study_depth_ternary.toml
  runs/sweeps/study_depth_ternary_replicates.toml runs/sweeps/study_depth_replicates.toml
  runs/sweeps/study_depth_box20.toml"}
NICE=${STUDY_NICE:-19}
# files a run directory holds that are for resuming it, not results (.gitignore)
skip() { case "$1" in checkpoint.npz|sweep-input.toml|restart.*|scene.data|.sweep.lock|*.tmp) return 0;; esac; return 1; }

finished() { grep -q '"state": "finished"' "$1/status.json" 2>/dev/null; }

# run directories (those with a status.json) under a root, relative to it: <run> or ternary/<run>
runs_under() { (cd "$1" 2>/dev/null && find . -mindepth 2 -maxdepth 3 -name status.json -printf '%h\n' | sed 's|^\./||' | sort); }

# A background job keeps every descriptor of the shell that started it: a pipe held open that
# way keeps a caller such as `resume | tail` (or a CI step, or ssh) waiting for hours. Closes
# all but 0-2 in the subshell that starts a job.
close_inherited() {
  local fd
  for fd in $(ls /proc/$BASHPID/fd 2>/dev/null); do
    [ "$fd" -gt 2 ] 2>/dev/null && eval "exec $fd>&-" 2>/dev/null
  done
  return 0
}

# A cut-off session's machine comes back with the worktree's tracked and untracked files but
# not its ignored ones, and this repository's .gitignore ignores checkpoints: a deeper
# .gitignore in the worktree takes them back, so that a recovered run goes on from its latest
# checkpoint, not from the last one committed.
carry_checkpoints() {
  mkdir -p "$WT/results"
  printf '%s\n' "# written by runs/sweeps/study_depth_session.sh resume: checkpoints travel with" \
    "# a recovered worktree" '!checkpoint.npz' '!sweep-input.toml' > "$WT/results/.gitignore"
}

resume() {
  local start=1 auto=0
  for a in "$@"; do
    case "$a" in --no-start) start=0 ;; --autosave) auto=1 ;; *) echo "resume: unknown option $a" >&2; exit 2 ;; esac
  done
  if [ ! -d "$WT" ]; then
    git -C "$ROOT" worktree add --detach "$WT" "$COMMIT"
    # what has landed, then the runs under way from their last committed checkpoint
    mkdir -p "$WT/$SUB"
    [ ! -d "$ROOT/$SUB" ] || cp -r "$ROOT/$SUB/." "$WT/$SUB/"
    for rel in $(runs_under "$ROOT/$KEEP"); do
      rm -rf "${WT:?}/$SUB/$rel"
      mkdir -p "$WT/$SUB/$rel"
      cp -r "$ROOT/$KEEP/$rel/." "$WT/$SUB/$rel/"
      echo "resuming $rel from its committed checkpoint"
    done
    # rho3_fL0.2_theta25 ran to the old 4800 cap without a final checkpoint: it runs again from
    # the start (same seed) unless its rerun has landed or is under way
    local old=$WT/$SUB/rho3_fL0.2_theta25
    if [ -f "$old/config.toml" ] && grep -q '^duration = 4800.0' "$old/config.toml" \
        && [ ! -f "$old/checkpoint.npz" ]; then
      rm -rf "$old"
      echo "rho3_fL0.2_theta25: the 4800-cap run is left out of the worktree, to run again"
    fi
  else
    echo "worktree $WT exists: resuming what it holds (locks of dead runs removed)"
    # a worktree carried to another machine without its ignored files has a run's status and
    # profiles but no checkpoint, and the sweep would start that run again from t = 0: the
    # committed checkpoint takes its place
    for rel in $(runs_under "$ROOT/$KEEP"); do
      local dst=$WT/$SUB/$rel
      finished "$dst" && continue
      [ -f "$dst/checkpoint.npz" ] && continue
      rm -rf "$dst"
      mkdir -p "$dst"
      cp -r "$ROOT/$KEEP/$rel/." "$dst/"
      echo "resuming $rel from its committed checkpoint (the worktree had none)"
    done
  fi
  find "$WT/results" -name .sweep.lock -delete
  # The sweep files are the study's configuration and may be newer than its code (a lifted
  # steady-state stop, a longer cap: changes the sweep carries runs under way through); the
  # worktree's own, at COMMIT, would refuse a run that went on under the newer ones.
  for f in $SWEEPS; do
    [ ! -f "$ROOT/$f" ] || { mkdir -p "$(dirname "$WT/$f")" && cp "$ROOT/$f" "$WT/$f"; }
  done
  carry_checkpoints
  if [ "$start" = 1 ]; then
    # the redirections on the whole job, and exec: no shell is left holding the caller's output
    # setsid starts a new session, and with the kernel's autogroup scheduling
    # (/proc/sys/kernel/sched_autogroup_enabled = 1) a session competes as a whole with the others
    # whatever its processes' niceness: the group's own niceness has to be set from inside it
    # (measured: niced runs in their own session took ~37 % of a core each beside the tests, 11 %
    # once their group was niced too)
    (cd "$WT" && close_inherited && exec setsid nohup sh -c \
      'echo "$0" > /proc/self/autogroup 2> /dev/null; exec nice -n "$0" "$@"' "$NICE" python -m taichi_chute.sweep $SWEEPS \
      --workers 2 --threads-per-run 1) > "$LOG" 2>&1 < /dev/null &
    echo "sweep started in $WT, log $LOG"
  fi
  if [ "$auto" = 1 ]; then
    (close_inherited && exec setsid nohup sh -c \
      'echo "$0" > /proc/self/autogroup 2> /dev/null; exec nice -n "$0" "$@"' "$NICE" "$ROOT/runs/sweeps/study_depth_session.sh" autosave) \
      > "$WT/autosave.log" 2>&1 < /dev/null &
    echo "autosave every 25 min, log $WT/autosave.log"
  fi
}

# stdin to stdout: "/any/prefix/results/x" -> "results/x" (and runs/) in a JSON string or a CSV
# cell; the shortest prefix, so a later results/ inside the path stays
relative_paths() {
  python3 -c 'import re, sys
text = sys.stdin.read()
text = re.sub(r"(?<=[\x22,\n])/[^\x22,\n]*?/(?=(?:results|runs)/)", "", text)
sys.stdout.write(re.sub(r"^/[^\x22,\n]*?/(?=(?:results|runs)/)", "", text))'
}

LANDED=()      # runs the last land copied
AMEND=""       # this process's last save that landed nothing: amended while it is still HEAD

land() {
  [ -d "$WT/$SUB" ] || { echo "no worktree at $WT" >&2; exit 2; }
  LANDED=()
  for rel in $(runs_under "$WT/$SUB"); do
    local src=$WT/$SUB/$rel dst=$ROOT/$SUB/$rel
    finished "$src" || continue
    [ -f "$dst/status.json" ] && cmp -s "$src/status.json" "$dst/status.json" && continue
    rm -rf "$dst"
    mkdir -p "$dst"
    for f in "$src"/*; do skip "$(basename "$f")" || cp -r "$f" "$dst/"; done
    rm -rf "${ROOT:?}/$KEEP/$rel"
    LANDED+=("$rel")
    echo "landed $rel"
  done
  # the sweep indexes say which runs are finished, queued or under way. The sweep at COMMIT
  # writes absolute paths into them, which name the worktree of one machine (and an index
  # carried over from an earlier machine names that one's checkout): this checkout keeps them
  # relative to the repository, every absolute path cut before its results/ or runs/
  for ix in $(cd "$WT/$SUB" && find . -maxdepth 2 -name 'index.*' | sed 's|^\./||'); do
    mkdir -p "$(dirname "$ROOT/$SUB/$ix")"
    relative_paths < "$WT/$SUB/$ix" > "$ROOT/$SUB/$ix.tmp"
    mv "$ROOT/$SUB/$ix.tmp" "$ROOT/$SUB/$ix"
  done
}

save() {
  land
  for rel in $(runs_under "$WT/$SUB"); do
    local src=$WT/$SUB/$rel
    finished "$src" && continue
    [ -f "$src/checkpoint.npz" ] || continue
    rm -rf "${ROOT:?}/$KEEP/$rel"
    mkdir -p "$ROOT/$KEEP/$rel"
    cp -r "$src/." "$ROOT/$KEEP/$rel/"
    # and not a file the run was writing at that instant (it renames it into place when whole)
    rm -f "$ROOT/$KEEP/$rel/.sweep.lock" "$ROOT/$KEEP/$rel/"*.tmp
    echo "saved $rel (in flight)"
  done
  cd "$ROOT"
  local paths=() p
  for p in "$SUB" "$KEEP"; do
    # KEEP goes when its last run lands; its tracked files still have to leave the index.
    # SUB keeps the repository's ignore list (checkpoints), KEEP is forced past it.
    if [ -d "$p" ] || [ -n "$(git ls-files -- "$p")" ]; then
      if [ "$p" = "$KEEP" ]; then git add -A -f "$p"; else git add -A "$p"; fi
    fi
    # a pathspec git knows nothing of would fail the commit
    [ -n "$(git ls-files -- "$p")" ] && paths+=("$p")
  done
  [ ${#paths[@]} -gt 0 ] || { echo "nothing to commit"; return 0; }
  if git diff --cached --quiet -- "${paths[@]}"; then
    echo "nothing to commit"
    return 0
  fi
  local msg=${1:-results: landed and in-flight runs (${SUB#results/})} amended=0
  if [ ${#LANDED[@]} -gt 0 ]; then
    msg="$msg; landed ${LANDED[*]}"
  elif [ -n "$AMEND" ] && amend_if_head "$AMEND" "$msg" "${paths[@]}"; then
    amended=1
  fi
  [ "$amended" = 1 ] || git commit -q -m "$msg" -- "${paths[@]}" || return 1
  # a landing is never amended: HEAD is the landing now, so the old AMEND no longer matches
  [ ${#LANDED[@]} -gt 0 ] || AMEND=$(git rev-parse HEAD)
  git log --oneline -1
  [ "$amended" = 0 ] || echo "(amended the previous autosave)"
}

# Replaces commit $1 by one with the staged PATHS and message $2, only if HEAD is still $1.
# `git commit --amend` would check HEAD and move it in two steps, and a commit made by anyone in
# between would be the one replaced; here the move is a compare-and-swap on the branch.
amend_if_head() {
  local old=$1 msg=$2 tmp tree new
  shift 2
  [ "$(git rev-parse -q --verify HEAD)" = "$old" ] || return 1
  tmp=$(mktemp) || return 1
  # old's tree with PATHS as they are staged now: the rest of the caller's index stays out
  GIT_INDEX_FILE=$tmp git read-tree "$old" &&
    GIT_INDEX_FILE=$tmp git rm -r -q --cached --ignore-unmatch -- "$@" &&
    git ls-files -s -- "$@" | GIT_INDEX_FILE=$tmp git update-index --index-info &&
    tree=$(GIT_INDEX_FILE=$tmp git write-tree) &&
    new=$(git commit-tree "$tree" $(git rev-parse "$old^@" | sed 's/^/-p /') -m "$msg") &&
    git update-ref -m "commit (amend): $msg" HEAD "$new" "$old" 2>/dev/null
  local rc=$?
  rm -f "$tmp"
  return $rc
}

# the sweep running in the worktree, by its working directory (Linux /proc); where that cannot
# be told, it counts as running
sweep_running() {
  [ -d /proc ] || return 0
  local wt p
  wt=$(cd "$WT" && pwd -P)
  for p in $(pgrep -f "taichi_chute.sweep" 2>/dev/null); do
    [ "$(readlink "/proc/$p/cwd" 2>/dev/null)" = "$wt" ] && return 0
  done
  return 1
}

autosave() {
  local minutes=${1:-25}
  if ! awk -v m="$minutes" 'BEGIN { exit !(m ~ /^[0-9]*\.?[0-9]+$/ && m > 0) }'; then
    echo "autosave: MINUTES must be a positive number, got '$minutes'" >&2
    exit 2
  fi
  while true; do
    sleep "$(awk -v m="$minutes" 'BEGIN { print m * 60 }')"
    sweep_running || break
    echo "== $(date -u +%FT%TZ)"
    save "results: ${SUB#results/} checkpoints of the runs under way ($(date -u +%H:%M) UTC)" || true
  done
  echo "== $(date -u +%FT%TZ): no sweep runs in $WT; a last save"
  save "results: ${SUB#results/} after the sweep stopped ($(date -u +%H:%M) UTC)" || true
}

main() {
  case "${1:-}" in
    resume) shift; resume "$@" ;;
    land) land ;;
    save) shift; save "$@" ;;
    autosave) shift; autosave "$@" ;;
    *) sed -n '2,22p' "$0"; exit 2 ;;
  esac
}

# one line, read whole before it runs: a checkout updated under a running autosave does not
# change what it does
main "$@"; exit $?
