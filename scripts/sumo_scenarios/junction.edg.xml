<?xml version="1.0" encoding="UTF-8"?>
<!-- The approach `w_in` has three lanes of 3.5 m at 50 km/h: right turn and straight on
     (0), straight on (1), left turn only (2) (junction.con.xml); beyond the junction two lanes
     on, one lane each way on the cross street. -->
<edges>
  <edge id="w_in" from="w" to="jn" numLanes="3" speed="13.89" width="3.5"/>
  <edge id="e_out" from="jn" to="e" numLanes="2" speed="13.89" width="3.5"
        shape="11.6200236,48.2099727 11.6235297,48.2113217"/>
  <edge id="n_in" from="n" to="jn" numLanes="1" speed="13.89" width="3.5"/>
  <edge id="n_out" from="jn" to="n" numLanes="1" speed="13.89" width="3.5"/>
  <edge id="s_in" from="s" to="jn" numLanes="1" speed="13.89" width="3.5"/>
  <edge id="s_out" from="jn" to="s" numLanes="1" speed="13.89" width="3.5"/>
</edges>
