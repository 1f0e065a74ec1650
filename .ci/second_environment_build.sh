#!/usr/bin/env bash
# Second-environment check of the main job (README command 1):
#
#     pip install -e . -c .ci/constraints-core.txt && kintsugi report build --data data --out reports
#
# What it checks.  The pages are built twice from the same commit, and both builds and the shipped
# reports/ of that commit are compared byte by byte (cmp, and sha256 of every file; a file present in one
# tree only counts as a difference):
#   * host:    this machine's python3 (whatever `python3` is on PATH, e.g. pyenv's 3.11.7), a fresh
#              `python3 -m venv`, this machine's pip configuration (indexes, find-links), this HOME's caches;
#   * chroot:  a fresh Debian bookworm root made by debootstrap, with Debian's own python3 / python3-venv /
#              python3-pip (3.11.2, a different interpreter build), a clean environment (env -i), an empty
#              HOME and packages from PyPI only (none of the host's pip configuration or wheel folders;
#              only /etc/resolv.conf and the locally added CA certificates go in, for the network);
#   * shipped: reports/ as committed in that commit.
# The source of both builds is `git archive <commit>` of HEAD (the committed files only: uncommitted edits
# and untracked files in the working tree are NOT part of the check), unpacked at two absolute paths that
# differ from each other and from the repository's (WORKDIR/host/kintsugi, and /opt/kintsugi inside the
# chroot), so a page that embeds a path, a host-specific value or the interpreter's version shows up as a
# difference.  The pip line is README command 1's, verbatim, run in each copy's .venv; each build writes
# into a scratch folder outside its copy.  Before the chroot install, every pinned distribution's
# Requires-Python (read from the host install) is checked against the chroot's interpreter version.
#
# What it cannot check.  Both builds run on this machine: same CPU (instruction sets, hence the same SIMD
# code paths in numpy / OpenBLAS), same kernel, same clock and network, so it says nothing about another
# CPU family, kernel or architecture.  Both install the same pinned wheels, so other builds of the
# dependencies (conda, distribution packages, source builds) are not tested either.
#
# Usage:  bash .ci/second_environment_build.sh [--pin NAME==VERSION]... [WORKDIR]
#   WORKDIR (default: a new mktemp folder under /var/tmp) holds the Debian root, both copies, their venvs,
#   the pages, the hash lists, logs and diffs; it must lie outside the repository.  A WORKDIR with a
#   finished Debian root from an earlier run reuses that root (copies, venvs and pages are always new).
#   --pin NAME==VERSION replaces NAME's line of .ci/constraints-core.txt in BOTH copies (never in the
#   repository) -- a diagnostic for when the verbatim line cannot install; such a run says it is not
#   verbatim.  Run as root (debootstrap, chroot, mount).  Needs deb.debian.org and PyPI.
# Exit status: 0 every file identical in the three trees; 1 a file differs or is missing from a tree;
#   2 bad usage or a failed setup step; 3 README command 1 (install or build) failed in an environment.
set -euo pipefail

SUITE=bookworm
MIRROR=http://deb.debian.org/debian
NICE=(nice -n 19)              # every heavy step runs at the lowest priority: the machine has other work
PIP_LINE='pip install -e . -c .ci/constraints-core.txt'   # README command 1, verbatim
CHROOT_SRC=/opt/kintsugi        # the copy's absolute path inside the chroot
CHROOT_OUT=/opt/kintsugi-pages  # the chroot build's output folder (inside the chroot)

die() { echo "error: $*" >&2; exit 2; }
t_start=$(date +%s)
step() { echo; echo "=== $1 ($(( $(date +%s) - t_start )) s)"; }

pins=()
work_arg=
while [[ $# -gt 0 ]]; do
  case $1 in
    --pin) [[ $# -ge 2 && $2 =~ ^[A-Za-z0-9._-]+==[A-Za-z0-9.+!_-]+$ ]] || die "--pin needs NAME==VERSION"
           pins+=("$2"); shift 2 ;;
    -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d'; exit 0 ;;
    -*) die "unknown option $1 (usage: $0 [--pin NAME==VERSION]... [WORKDIR])" ;;
    *) [[ -z $work_arg ]] || die "one WORKDIR only"; work_arg=$1; shift ;;
  esac
done
[[ $(id -u) -eq 0 ]] || die "run as root (debootstrap, chroot and mount need it)"
repo=$(realpath "$(git -C "$(dirname "$0")/.." rev-parse --show-toplevel)")
if [[ -n $work_arg ]]; then
  work=$(realpath -m "$work_arg")
else
  work=$(mktemp -d /var/tmp/kintsugi-second-env.XXXXXX)
fi
case "$work/" in
  "$repo"/*|/work/main/*) die "WORKDIR $work lies inside the repository; give a folder outside it" ;;
esac
mkdir -p "$work"
root="$work/rootfs"
host_dir="$work/host"
host_src="$host_dir/kintsugi"
host_out="$host_dir/pages"
shipped="$work/shipped"
chroot_out="$root$CHROOT_OUT"

commit=$(git -C "$repo" rev-parse HEAD)
echo "repository $repo, commit $commit ($(git -C "$repo" log -1 --format=%cI "$commit"))"
echo "work folder $work; started $(date -u +%Y-%m-%dT%H:%M:%SZ)"
if [[ -n $(git -C "$repo" status --porcelain) ]]; then
  echo "note: the working tree has uncommitted or untracked files; they are not part of this check"
fi
if ! git -C "$repo" diff --quiet "$commit" -- reports; then
  echo "note: the working tree's reports/ differs from the commit's; the commit's reports/ is compared"
fi
# Pages list the data files' hashes and show the analyses' output: a commit that changes data/, analyses/,
# the package or the pins after reports/ was last committed makes the shipped pages stale, not irreproducible.
reports_commit=$(git -C "$repo" log -1 --format=%H "$commit" -- reports)
mapfile -t stale_inputs < <(git -C "$repo" diff --name-only "$reports_commit" "$commit" -- \
  data analyses kintsugi_stats pyproject.toml .ci/constraints-core.txt)
if [[ ${#stale_inputs[@]} -gt 0 ]]; then
  echo "note: reports/ was last committed in ${reports_commit:0:7}; since then ${#stale_inputs[@]} input file(s) changed," \
       "so the shipped pages may differ from a build of this commit: ${stale_inputs[*]}"
fi
if [[ ${#pins[@]} -gt 0 ]]; then
  echo "NOT VERBATIM: .ci/constraints-core.txt changed in both copies: ${pins[*]}"
fi

# --- unmount whatever this script mounted, on any exit -----------------------------------------------
mounted=()
cleanup() {
  local i
  for (( i=${#mounted[@]}-1; i>=0; i-- )); do
    umount "${mounted[i]}" 2>/dev/null || umount -l "${mounted[i]}" || echo "warning: could not unmount ${mounted[i]}" >&2
  done
  mounted=()
}
trap cleanup EXIT

unpack_copy() {  # unpack_copy DEST: the commit's files, with --pin applied to its constraints file
  local dest=$1 pin name
  mkdir -p "$dest"
  git -C "$repo" archive --format=tar "$commit" | tar -x -C "$dest"
  for pin in ${pins[@]+"${pins[@]}"}; do
    name=${pin%%==*}
    grep -qi "^$name==" "$dest/.ci/constraints-core.txt" || die "--pin $pin: $name is not in .ci/constraints-core.txt"
    sed -i "s/^$name==.*/$pin/I" "$dest/.ci/constraints-core.txt"
  done
}

# --- the sources: one git archive of the commit --------------------------------------------------------
step "sources: git archive $commit"
rm -rf "$host_dir" "$shipped"
mkdir -p "$host_dir" "$shipped"
unpack_copy "$host_src"
git -C "$repo" archive --format=tar "$commit" reports | tar -x -C "$shipped" --strip-components=1
echo "$(git -C "$repo" ls-tree -r --name-only "$commit" | wc -l) files in the archive," \
     "$(find "$shipped" -type f | wc -l) under reports/"

# --- host build: this machine's python3 in a fresh venv ------------------------------------------------
step "host build: fresh venv of this machine's python3, copy at $host_src"
host_path=$PATH
if [[ -n ${VIRTUAL_ENV:-} ]]; then  # a caller's activated venv must not be the base interpreter
  host_path=$(tr ':' '\n' <<<"$PATH" | grep -vxF "$VIRTUAL_ENV/bin" | paste -sd:)
fi
host_ok=1
if ! (
  set -euo pipefail
  cd "$host_src"
  export PATH=$host_path
  unset VIRTUAL_ENV PYTHONPATH PYTHONHOME
  "${NICE[@]}" python3 -m venv .venv
  . .venv/bin/activate
  python -c 'import platform, sys; print("host python", platform.python_version(), "|", sys.version.replace("\n", " "), "|", sys.base_prefix)'
  echo "host pip $(pip --version | cut -d' ' -f2)"
  "${NICE[@]}" $PIP_LINE
  pip freeze --all > "$host_dir/pip-freeze.txt"
  t0=$(date +%s)
  "${NICE[@]}" kintsugi report build --data data --out "$host_out"
  echo "host report build: $(( $(date +%s) - t0 )) s"
) > >(tee "$host_dir/build.log") 2>&1; then
  echo "FAILED: README command 1 on the host (log: $host_dir/build.log)"; host_ok=0
fi

# --- Debian root: debootstrap, then Debian's python3 inside it -----------------------------------------
step "Debian $SUITE root at $root"
if [[ ! -f "$root/.kintsugi-root-done" ]]; then
  if ! command -v debootstrap >/dev/null; then
    apt-get update || true   # a machine's extra apt sources may be unreachable; Debian's own suffice
    DEBIAN_FRONTEND=noninteractive apt-get install -y debootstrap
  fi
  rm -rf "$root"
  "${NICE[@]}" debootstrap --variant=minbase "$SUITE" "$root" "$MIRROR"
  cat > "$root/etc/apt/sources.list" <<EOF
deb $MIRROR $SUITE main
deb $MIRROR $SUITE-updates main
deb http://deb.debian.org/debian-security $SUITE-security main
EOF
  touch "$root/.kintsugi-root-needs-python" "$root/.kintsugi-root-done"
else
  echo "reusing the Debian root of an earlier run"
fi
cp /etc/resolv.conf "$root/etc/resolv.conf"
mount -t proc proc "$root/proc"
mounted+=("$root/proc")

in_chroot() {  # a clean environment: nothing of this shell's variables, pip configuration or venv
  "${NICE[@]}" chroot "$root" /usr/bin/env -i HOME=/root LANG=C.UTF-8 TERM=dumb \
    PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    DEBIAN_FRONTEND=noninteractive PIP_PROGRESS_BAR=off /bin/bash -euo pipefail -c "$1"
}
if [[ -f "$root/.kintsugi-root-needs-python" ]]; then
  in_chroot 'apt-get update && apt-get -y upgrade && apt-get install -y --no-install-recommends python3 python3-venv python3-pip ca-certificates'
  rm "$root/.kintsugi-root-needs-python"
fi
# The one host file besides resolv.conf that goes in: certificate authorities added locally to this machine's
# trust store (/usr/local/share/ca-certificates), e.g. a network's TLS-inspecting egress proxy, without which
# no https connection to PyPI verifies.  Public certificates only; Debian's own bundle is the chroot's.
rm -f "$root"/usr/local/share/ca-certificates/host-*.crt
shopt -s nullglob
for crt in /usr/local/share/ca-certificates/*.crt; do
  cp "$crt" "$root/usr/local/share/ca-certificates/host-$(basename "$crt")"
done
shopt -u nullglob
in_chroot 'update-ca-certificates >/dev/null && echo "chroot trust store: Debian ca-certificates $(dpkg-query -W -f="\${Version}" ca-certificates)$(ls /usr/local/share/ca-certificates | sed "s/^/ + /" | tr "\n" " ")"'
chroot_py=$(in_chroot 'python3 -c "import platform; print(platform.python_version())"')
echo "chroot python3 $chroot_py (Debian package $(in_chroot 'dpkg-query -W -f="\${Version}" python3.11'))"

# --- the pins' Requires-Python against the chroot's interpreter (metadata of the host install) ---------
step "pinned distributions whose Requires-Python excludes Python $chroot_py"
[[ $host_ok == 1 ]] && "$host_src/.venv/bin/python" - "$host_src/.ci/constraints-core.txt" "$chroot_py" <<'EOF' | tee "$work/requires-python.txt"
import sys
from importlib.metadata import PackageNotFoundError, metadata
from packaging.specifiers import SpecifierSet
constraints, target = sys.argv[1], sys.argv[2]
bad = 0
for line in open(constraints):
    line = line.split("#")[0].strip()
    if "==" not in line:
        continue
    name, version = line.split("==")
    try:
        spec = metadata(name).get("Requires-Python") or ""
    except PackageNotFoundError:
        continue  # pinned for the full stack only; not in the core install
    if spec and not SpecifierSet(spec).contains(target):
        bad += 1
        print(f"  {name}=={version} requires Python {spec}")
print(f"  {bad} pin(s) that pip cannot install on Python {target}" if bad else "  none")
EOF
[[ $host_ok == 1 ]] || echo "  (not checked: the host install failed)"

# --- chroot build: the same archive at another path, Debian's python3 ----------------------------------
step "chroot build: Debian's python3, copy at $CHROOT_SRC"
rm -rf "$root$CHROOT_SRC" "$chroot_out" "$root/root/.cache" "$root/opt/pip-freeze.txt"
unpack_copy "$root$CHROOT_SRC"
chroot_ok=1
if ! in_chroot "
  cd $CHROOT_SRC
  python3 -m venv .venv
  . .venv/bin/activate
  python -c 'import platform, sys; print(\"chroot python\", platform.python_version(), \"|\", sys.version.replace(\"\\n\", \" \"), \"|\", sys.base_prefix)'
  echo \"chroot pip \$(pip --version | cut -d' ' -f2); pip configuration: \$(pip config list | tr '\\n' ' ')\"
  $PIP_LINE
  pip freeze --all > /opt/pip-freeze.txt
  t0=\$(date +%s)
  kintsugi report build --data data --out $CHROOT_OUT
  echo \"chroot report build: \$(( \$(date +%s) - t0 )) s\"
" > >(tee "$work/chroot-build.log") 2>&1; then
  echo
  echo "FAILED: README command 1 in the Debian chroot (Python $chroot_py); log: $work/chroot-build.log"
  grep -E "^ERROR|conflict is caused by|depends on|user requested" "$work/chroot-build.log" | sed 's/^/  /' || true
  chroot_ok=0
fi
[[ $chroot_ok == 0 ]] || cp "$root/opt/pip-freeze.txt" "$work/chroot-pip-freeze.txt"
cleanup

# --- comparison: every file of the three trees, byte by byte -------------------------------------------
step "comparison: host, chroot, shipped"
if [[ $host_ok == 1 && $chroot_ok == 1 ]]; then
  echo "installed distributions, host (<) vs chroot (>), pip freeze --all without the editable kintsugi lines:"
  if diff <(grep -v '^-e \|^#' "$host_dir/pip-freeze.txt") <(grep -v '^-e \|^#' "$work/chroot-pip-freeze.txt"); then
    echo "  identical"
  fi
fi
names=(host chroot shipped)
dirs=("$host_out" "$chroot_out" "$shipped")
built=("$host_ok" "$chroot_ok" 1)   # a tree whose build failed is left out of the comparison
for i in 0 1 2; do
  [[ ${built[i]} == 1 ]] || continue
  (cd "${dirs[i]}" && find . -type f -printf '%P\n' | LC_ALL=C sort | xargs -r -d '\n' "${NICE[@]}" sha256sum) \
    > "$work/sha256-${names[i]}.txt"
done
mapfile -t files < <(for i in 0 1 2; do [[ ${built[i]} != 1 ]] || (cd "${dirs[i]}" && find . -type f -printf '%P\n'); done | LC_ALL=C sort -u)
rm -rf "$work/diffs"; mkdir -p "$work/diffs"
n_same=0; n_diff=0
printf '\n%-36s %-12s %-12s %-12s %s\n' file host chroot shipped result
for f in "${files[@]}"; do
  short=(); present=()
  for i in 0 1 2; do
    if [[ ${built[i]} != 1 ]]; then
      short+=("not-built"); present+=(x)
    elif [[ -f "${dirs[i]}/$f" ]]; then
      short+=("$(sha256sum "${dirs[i]}/$f" | cut -c1-12)"); present+=(1)
    else
      short+=("absent"); present+=(0)
    fi
  done
  notes=()
  for pair in "0 1" "0 2" "1 2"; do
    read -r a b <<<"$pair"
    if [[ ${present[a]} == 1 && ${present[b]} == 1 ]] && ! cmp -s "${dirs[a]}/$f" "${dirs[b]}/$f"; then
      notes+=("${names[a]}!=${names[b]}")
      diff "${dirs[a]}/$f" "${dirs[b]}/$f" > "$work/diffs/${f//\//_}.${names[a]}-vs-${names[b]}.diff" || true
    fi
  done
  for i in 0 1 2; do [[ ${present[i]} != 0 ]] || notes+=("absent-in-${names[i]}"); done
  if [[ ${#notes[@]} -eq 0 ]]; then result=identical; n_same=$((n_same + 1)); else result=${notes[*]}; n_diff=$((n_diff + 1)); fi
  printf '%-36s %-12s %-12s %-12s %s\n' "$f" "${short[@]}" "$result"
done
echo
echo "${#files[@]} files: $n_same identical in all the trees built, $n_diff differing or missing"
failed_in=$([[ $host_ok == 1 ]] || echo -n "host "; [[ $chroot_ok == 1 ]] || echo -n "chroot")
[[ -z $failed_in ]] || echo "(README command 1 FAILED in: $failed_in; that tree is not compared)"
[[ ${#pins[@]} -eq 0 ]] || echo "(NOT VERBATIM: both builds installed with ${pins[*]})"
for d in "$work"/diffs/*.diff; do
  [[ -e $d ]] || continue
  echo
  echo "--- $(basename "$d") ($(grep -c '^[<>]' "$d") changed lines; first 20, each cut at 240 characters)"
  grep -m 20 '^[<>]' "$d" | cut -c1-240   # grep -m, not head: no SIGPIPE under pipefail
done
echo
echo "total $(( $(date +%s) - t_start )) s; hash lists, logs and full diffs in $work"
echo "(remove it with: rm -rf $work  -- once nothing is mounted under $root: findmnt -R $root)"
[[ $host_ok == 1 && $chroot_ok == 1 ]] || exit 3
[[ $n_diff -eq 0 ]] || exit 1
