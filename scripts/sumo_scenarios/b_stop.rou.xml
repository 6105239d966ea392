<?xml version="1.0" encoding="UTF-8"?>
<!-- (b) A vehicle stops in the right lane for 45 s (a breakdown: a `<stop>` on the lane, not a
     parking area) in dense traffic on two lanes; the vehicles behind it queue, and some get
     round it through the left lane. -->
<routes>
  <vType id="car" vClass="passenger" length="4.5" minGap="2.5" maxSpeed="30"
         speedFactor="normc(1.0,0.1,0.7,1.3)" sigma="0.5"/>
  <route id="r" edges="e0"/>
  <!-- SUMO wants the file sorted by departure time: the flow (from 0 s) comes first. -->
  <flow id="car" type="car" route="r" begin="0" end="120" vehsPerHour="3000"
        departLane="random" departSpeed="desired" departPos="base"/>
  <vehicle id="blocker" type="car" route="r" depart="10" departLane="0" departSpeed="desired">
    <stop lane="e0_0" endPos="600" duration="45"/>
  </vehicle>
</routes>
