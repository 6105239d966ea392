<?xml version="1.0" encoding="UTF-8"?>
<!-- The straight road of road.nod.xml (1 km, bearing about 60 degrees) with two nodes
     between, at 400 m and 600 m: the edges of drop.edg.xml narrow from three lanes to two
     between them. -->
<nodes>
  <node id="n0" x="11.600000" y="48.200000"/>
  <node id="na" x="11.604673" y="48.201799"/>
  <node id="nb" x="11.607010" y="48.202698"/>
  <node id="n1" x="11.611683" y="48.204497"/>
</nodes>
