<?xml version="1.0" encoding="UTF-8"?>
<!-- (d) The same breakdown on a one-lane road: nobody can get round, so the vehicles behind
     come to a standstill one after the other and a stationary queue builds for 45 s. -->
<routes>
  <vType id="car" vClass="passenger" length="4.5" minGap="2.5" maxSpeed="30"
         speedFactor="normc(1.0,0.1,0.7,1.3)" sigma="0.5"/>
  <route id="r" edges="e0"/>
  <!-- SUMO wants the file sorted by departure time: the flow (from 0 s) comes first. -->
  <flow id="car" type="car" route="r" begin="0" end="120" vehsPerHour="900"
        departLane="0" departSpeed="desired" departPos="base"/>
  <vehicle id="blocker" type="car" route="r" depart="10" departLane="0" departSpeed="desired">
    <stop lane="e0_0" endPos="600" duration="45"/>
  </vehicle>
</routes>
