<?xml version="1.0" encoding="UTF-8"?>
<!-- (i) An on-ramp: 1 000 vehicles/h on the two-lane road, 400 vehicles/h joining from the
     ramp, which merge left from the acceleration lane before it ends; road traffic makes
     room and overtakes. -->
<routes>
  <vType id="car" vClass="passenger" length="4.5" minGap="2.5" maxSpeed="40"
         speedFactor="normc(1.0,0.15,0.6,1.4)" sigma="0.5" lcSpeedGain="1.5" lcKeepRight="1.0"
         lcCooperative="1.0"/>
  <vType id="truck" vClass="truck" length="12" minGap="3" maxSpeed="22.5"
         speedFactor="normc(0.9,0.05,0.8,1.0)" sigma="0.5"/>
  <route id="road" edges="m0 acc m2"/>
  <route id="onramp" edges="ramp acc m2"/>
  <flow id="car" type="car" route="road" begin="0" end="150" vehsPerHour="850"
        departLane="random" departSpeed="desired" departPos="base"/>
  <flow id="truck" type="truck" route="road" begin="0" end="150" vehsPerHour="150"
        departLane="0" departSpeed="desired" departPos="base"/>
  <flow id="ramp" type="car" route="onramp" begin="0" end="150" vehsPerHour="400"
        departLane="0" departSpeed="desired" departPos="base"/>
</routes>
