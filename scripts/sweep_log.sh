# shellcheck shell=bash
# Sourced by the bench scripts. sweep_rows LOG: one line "k wall filtering decoding writing" (in
# seconds) per sweep status line that `shiftstack filter` wrote to LOG.
sweep_rows() {
  sed -n 's/.*pass \([0-9]*\)\/[0-9]* in \([0-9.]*\)s.*filtering \([0-9.]*\)s, beside it decoding \([0-9.]*\)s and writing \([0-9.]*\)s.*/\1 \2 \3 \4 \5/p' \
    "$1"
}
