<?xml version="1.0" encoding="UTF-8"?>
<!-- The left lane of e0 has no successor: its vehicles must change lanes before `na`. The
     left lane of e2 is reached only by changing lanes. -->
<connections>
  <connection from="e0" to="e1" fromLane="0" toLane="0"/>
  <connection from="e0" to="e1" fromLane="1" toLane="1"/>
  <connection from="e1" to="e2" fromLane="0" toLane="0"/>
  <connection from="e1" to="e2" fromLane="1" toLane="1"/>
</connections>
