# PX4 parameter files (`NAME VALUE` lines, # comments), shared by the scripts that start PX4
# SITL. Source it, then:
#   px4_params_check FILE          exits 2 naming the first line that is not `NAME VALUE`
#   px4_params_set BIN I LOG FILE  waits for instance I's startup script (its log LOG; a first
#                                  boot resets every parameter in it), sets each parameter with
#                                  PX4's own `BIN/px4-param --instance I set` and reads it back

px4_params_check() {
  local file=$1 bad
  [ -f "$file" ] || { echo "--px4-params $file: no such file" >&2; exit 2; }
  bad=$(grep -vnE '^[[:space:]]*(#.*)?$|^[[:space:]]*[A-Z][A-Z0-9_]{0,15}[[:space:]]+-?[0-9.]+([eE][-+]?[0-9]+)?[[:space:]]*(#.*)?$' "$file" | head -1 || true)
  [ -z "$bad" ] || { echo "--px4-params $file: line ${bad%%:*} is not 'NAME VALUE': ${bad#*:}" >&2; exit 2; }
}

px4_params_set() {
  local bin=$1 i=$2 log=$3 file=$4 t name value got
  for ((t = 0; t < 120; t++)); do
    grep -q "Startup script returned successfully" "$log" 2>/dev/null && break
    sleep 0.5
  done
  grep -q "Startup script returned successfully" "$log" ||
    { echo "px4 instance $i did not finish its startup script in 60 s (see $log)" >&2; exit 1; }
  while read -r name value _; do
    case "$name" in ''|'#'*) continue ;; esac
    "$bin/px4-param" --instance "$i" set "$name" "$value" >/dev/null 2>&1 ||
      { echo "px4 instance $i: param set $name $value failed" >&2; exit 1; }
    got=$("$bin/px4-param" --instance "$i" show -q "$name" 2>/dev/null | tr -d '[:space:]')
    python3 -c 'import sys; a, b = float(sys.argv[1]), float(sys.argv[2]); sys.exit(abs(a - b) > 1e-4 * max(1.0, abs(b)))' "$got" "$value" ||
      { echo "px4 instance $i: $name reads back '$got', not $value" >&2; exit 1; }
  done < "$file"
}
