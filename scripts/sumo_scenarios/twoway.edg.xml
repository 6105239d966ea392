<?xml version="1.0" encoding="UTF-8"?>
<!-- Two lanes each way (3.5 m, 22 m/s), each carriageway to the right of its direction of
     travel; `ghost` is the wrong-way driver's path over the eastbound left lane. -->
<edges>
  <edge id="east" from="n0" to="n1" numLanes="2" speed="22" width="3.5"/>
  <edge id="west" from="n1" to="n0" numLanes="2" speed="22" width="3.5"/>
  <edge id="ghost" from="g1" to="g0" numLanes="1" speed="22" width="3.5" spreadType="center"/>
</edges>
