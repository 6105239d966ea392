<?xml version="1.0" encoding="UTF-8"?>
<!-- The ramp feeds the acceleration lane (`acc` lane 0), which has no successor: its vehicles
     must merge left before `nb`. The road's lanes run straight on. -->
<connections>
  <connection from="ramp" to="acc" fromLane="0" toLane="0"/>
  <connection from="m0" to="acc" fromLane="0" toLane="1"/>
  <connection from="m0" to="acc" fromLane="1" toLane="2"/>
  <connection from="acc" to="m2" fromLane="1" toLane="0"/>
  <connection from="acc" to="m2" fromLane="2" toLane="1"/>
</connections>
