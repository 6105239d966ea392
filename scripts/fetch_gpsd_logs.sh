#!/usr/bin/env bash
# Re-fetch the real gpsd receiver logs used as NMEA fixtures (fusion/tests/fixtures/gpsd/).
# Needs root on Debian 12 (bookworm) or a derivative; not run by CI (the logs are committed).
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
dest="$repo/fusion/tests/fixtures/gpsd"
src=/etc/apt/sources.list.d/bookworm-src.sources
if ! grep -rqs "deb-src" /etc/apt/sources.list /etc/apt/sources.list.d/; then
  cat > "$src" <<'SRC'
Types: deb-src
URIs: http://deb.debian.org/debian
Suites: bookworm
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
SRC
fi
apt-get update -qq
work="$(mktemp -d)"
cd "$work"
apt-get source --download-only gpsd=3.22-4.1+deb12u1
tar xf gpsd_3.22.orig.tar.xz
for f in bu353s4.log GPSmap-76S.log et-332.log garmin-geko201.log; do
  cp "gpsd-3.22/test/daemon/$f" "$dest/$f"
done
(cd "$dest" && sha256sum bu353s4.log GPSmap-76S.log et-332.log garmin-geko201.log)
echo "copied into $dest; compare the hashes with PROVENANCE.md"
