<?xml version="1.0" encoding="UTF-8"?>
<!-- (e) A lane drop: 1 200 vehicles/h departing on all three lanes; those in the left lane
     merge before it ends at 400 m, faster cars overtake again once the third lane is back. -->
<routes>
  <vType id="car" vClass="passenger" length="4.5" minGap="2.5" maxSpeed="40"
         speedFactor="normc(1.0,0.15,0.6,1.4)" sigma="0.5" lcSpeedGain="1.5" lcKeepRight="1.0"/>
  <vType id="truck" vClass="truck" length="12" minGap="3" maxSpeed="22.5"
         speedFactor="normc(0.9,0.05,0.8,1.0)" sigma="0.5"/>
  <route id="r" edges="e0 e1 e2"/>
  <flow id="car" type="car" route="r" begin="0" end="150" vehsPerHour="1000"
        departLane="random" departSpeed="desired" departPos="base"/>
  <flow id="truck" type="truck" route="r" begin="0" end="150" vehsPerHour="200"
        departLane="0" departSpeed="desired" departPos="base"/>
</routes>
