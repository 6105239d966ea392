<?xml version="1.0" encoding="UTF-8"?>
<!-- (g) A two-way road on the nodes of road.nod.xml, and the wrong-way driver's path: g1 -> g0
     lies 1.75 m to the right of n0 -> n1 (bearing 150 degrees from the road's 60), on the
     centre line of the eastbound carriageway's left lane (`east_1`), so the driver on it drives
     west in that lane. net2site.py leaves the `ghost` edge out of the site: it is no lane of
     the road. -->
<nodes>
  <node id="n0" x="11.600000" y="48.200000"/>
  <node id="n1" x="11.611683" y="48.204497"/>
  <node id="g0" x="11.6000118" y="48.1999864"/>
  <node id="g1" x="11.6116948" y="48.2044834"/>
</nodes>
