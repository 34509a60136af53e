#!/usr/bin/env bash
# Regenerates the README pictures: the built-in room baked with the default tone
# mapping and with a generated logarithmic false-colour scale, seen in view3dscene.
set -euo pipefail
cd "$(dirname "$0")"
tmp=$(mktemp -d)
gpubake demo -o "$tmp/tm" -q
gpubake demo -o "$tmp/fc" -q --fc-max 10000 --fc-steps 8 --fc-log 4
export XDG_CONFIG_HOME="$tmp/cfg"
for k in tm fc; do
    xvfb-run -a -s "-screen 0 800x600x24" view3dscene "$tmp/$k/room.wrl" --geometry 480x360 \
        -H --hide-menu --no-sound --screenshot 0 "$tmp/$k.png" >/dev/null
done
cp "$tmp/tm.png" room_reinhard.png
cp "$tmp/fc.png" room_falsecolor.png
cp "$tmp/fc/legend.png" room_falsecolor_legend.png
rm -rf "$tmp"
