<?xml version="1.0" encoding="UTF-8"?>
<!-- A two-lane road with an on-ramp: one ramp lane joins as a third (rightmost) lane at `na`,
     an acceleration lane that ends at `nb`; 25 m/s on the road, 16 m/s on the ramp. -->
<edges>
  <edge id="m0" from="n0" to="na" numLanes="2" speed="25" width="3.5"/>
  <edge id="ramp" from="r0" to="na" numLanes="1" speed="16" width="3.5"/>
  <edge id="acc" from="na" to="nb" numLanes="3" speed="25" width="3.5"/>
  <edge id="m2" from="nb" to="n1" numLanes="2" speed="25" width="3.5"/>
</edges>
