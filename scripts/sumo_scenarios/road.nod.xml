<?xml version="1.0" encoding="UTF-8"?>
<!-- Two nodes of a straight road, in WGS84 (x = longitude, y = latitude): 1 km north of
     Munich, bearing about 60 degrees. netconvert projects them with the UTM zone 32 given by
     make_traces.sh (its proj option), so the geo FCD output gives real latitudes and longitudes. -->
<nodes>
  <node id="n0" x="11.600000" y="48.200000"/>
  <node id="n1" x="11.611683" y="48.204497"/>
</nodes>
