<?xml version="1.0" encoding="UTF-8"?>
<!-- A lane drop over three edges: three lanes, two (the left lane ends at `na`), three again
     from `nb`; 25 m/s. -->
<edges>
  <edge id="e0" from="n0" to="na" numLanes="3" speed="25" width="3.5"/>
  <edge id="e1" from="na" to="nb" numLanes="2" speed="25" width="3.5"/>
  <edge id="e2" from="nb" to="n1" numLanes="3" speed="25" width="3.5"/>
</edges>
