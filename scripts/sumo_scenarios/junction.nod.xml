<?xml version="1.0" encoding="UTF-8"?>
<!-- (h) A signalised crossroads in WGS84 (x = longitude, y = latitude): the main road comes in
     from the south-west at a bearing of 60 degrees (400 m approach), the cross street runs at
     150 degrees, 200 m each side. `traffic_light` makes netconvert build a fixed-time signal
     program for the junction (`jn`). The far side of the main road (`e`) lies 3.5 m to the
     right of the approach's line, so that its two lanes continue the approach's right and
     middle lanes straight on (the left-turn lane is the approach's extra lane). -->
<nodes>
  <node id="jn" x="11.620000" y="48.210000" type="traffic_light"/>
  <node id="w" x="11.615325" y="48.208201"/>
  <node id="e" x="11.6235297" y="48.2113217"/>
  <node id="n" x="11.618650" y="48.211558"/>
  <node id="s" x="11.621350" y="48.208442"/>
</nodes>
