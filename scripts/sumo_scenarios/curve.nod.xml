<?xml version="1.0" encoding="UTF-8"?>
<!-- A curved avenue: from 48.2 N 11.6 E heading east, bending 60 degrees to the left on a
     900 m radius (about 940 m long); the shape is in curve.edg.xml. -->
<nodes>
  <node id="n0" x="11.6000000" y="48.2000000"/>
  <node id="n1" x="11.6105164" y="48.2040469"/>
</nodes>
