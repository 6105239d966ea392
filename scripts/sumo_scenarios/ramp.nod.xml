<?xml version="1.0" encoding="UTF-8"?>
<!-- The straight road of road.nod.xml (1 km, bearing about 60 degrees) with an on-ramp: the
     ramp starts 250 m before `na`, 40 m to the right of the road, and joins it at `na`; the
     acceleration lane it feeds runs to `nb`, 200 m on. -->
<nodes>
  <node id="n0" x="11.600000" y="48.200000"/>
  <node id="r0" x="11.602022" y="48.200364"/>
  <node id="na" x="11.604673" y="48.201799"/>
  <node id="nb" x="11.607010" y="48.202698"/>
  <node id="n1" x="11.611683" y="48.204497"/>
</nodes>
