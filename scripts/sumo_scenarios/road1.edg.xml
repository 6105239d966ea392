<?xml version="1.0" encoding="UTF-8"?>
<!-- One direction, one lane of 3.5 m, 22 m/s (80 km/h): the one-lane stop scenario. -->
<edges>
  <edge id="e0" from="n0" to="n1" numLanes="1" speed="22" width="3.5"/>
</edges>
