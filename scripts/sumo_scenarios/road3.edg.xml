<?xml version="1.0" encoding="UTF-8"?>
<!-- One direction, three lanes of 3.5 m, 30 m/s (108 km/h). -->
<edges>
  <edge id="e0" from="n0" to="n1" numLanes="3" speed="30" width="3.5"/>
</edges>
