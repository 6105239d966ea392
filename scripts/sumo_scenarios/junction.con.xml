<?xml version="1.0" encoding="UTF-8"?>
<!-- The turn lanes of the approach: a vehicle must be in the lane of its turn before the
     stop line, so vehicles change lanes on the approach, some of them in the queue. -->
<connections>
  <connection from="w_in" to="s_out" fromLane="0" toLane="0"/>
  <connection from="w_in" to="e_out" fromLane="0" toLane="0"/>
  <connection from="w_in" to="e_out" fromLane="1" toLane="1"/>
  <connection from="w_in" to="n_out" fromLane="2" toLane="0"/>
  <connection from="n_in" to="s_out" fromLane="0" toLane="0"/>
  <connection from="s_in" to="n_out" fromLane="0" toLane="0"/>
</connections>
