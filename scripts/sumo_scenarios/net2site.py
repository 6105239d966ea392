#!/usr/bin/python3
"""Writes the lanes of a SUMO network as a roadctx site file (GeoJSON).

Usage: net2site.py NET.net.xml OUT.geojson

Each lane becomes a `LineString` feature with `properties.id` (the SUMO lane id, e.g.
`e0_1`) and `properties.width_m`, drawn in the direction of travel, with its points turned
into WGS84 by SUMO itself (libsumo's `simulation.convertGeo`, the same PROJ definition that
made the network and that `--fcd-output.geo` uses), and `properties.next`: the lanes it
connects to across the next junction (SUMO's connections), so a vehicle moving on to the
next edge is a continuation. Internal (junction) lanes are left out, and so are the lanes
of edges named `ghost*`: a scenario's wrong-way driver's path, drawn over a carriageway of
the road against its direction (no lane of the road).
Needs the Debian `sumo` package (libsumo for /usr/bin/python3).
"""

import json
import sys

import libsumo  # from the Debian sumo package, for /usr/bin/python3


def main(net, out):
    libsumo.start(["sumo", "-n", net, "--no-step-log", "--no-warnings"])
    try:
        feats = []
        for lane in sorted(libsumo.lane.getIDList()):
            if lane.startswith(":") or lane.startswith("ghost"):
                continue
            coords = []
            for x, y in libsumo.lane.getShape(lane):
                lon, lat = libsumo.simulation.convertGeo(x, y)
                coords.append([round(lon, 9), round(lat, 9)])
            nxt = sorted({link[0] for link in libsumo.lane.getLinks(lane)
                          if not link[0].startswith(":")})
            feats.append({
                "type": "Feature",
                "properties": {"id": lane, "width_m": round(libsumo.lane.getWidth(lane), 3),
                               "next": nxt},
                "geometry": {"type": "LineString", "coordinates": coords},
            })
    finally:
        libsumo.close()
    with open(out, "w") as f:
        json.dump({"type": "FeatureCollection", "features": feats}, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: net2site.py NET.net.xml OUT.geojson")
    main(sys.argv[1], sys.argv[2])
