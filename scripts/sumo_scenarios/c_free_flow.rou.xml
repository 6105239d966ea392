<?xml version="1.0" encoding="UTF-8"?>
<!-- (c) Free flow: 600 vehicles/h on three lanes (about one every 18 s per lane), all at
     the same desired speed (no speed deviation, no driver imperfection) and with every
     lane-change motivation off, so nobody stops, catches up or changes lane. -->
<routes>
  <vType id="car" vClass="passenger" length="4.5" minGap="2.5" maxSpeed="30"
         speedFactor="1" speedDev="0" sigma="0"
         lcStrategic="0" lcCooperative="0" lcSpeedGain="0" lcKeepRight="0"/>
  <route id="r" edges="e0"/>
  <flow id="l0" type="car" route="r" begin="0" end="150" vehsPerHour="200"
        departLane="0" departSpeed="desired" departPos="base"/>
  <flow id="l1" type="car" route="r" begin="3" end="150" vehsPerHour="200"
        departLane="1" departSpeed="desired" departPos="base"/>
  <flow id="l2" type="car" route="r" begin="6" end="150" vehsPerHour="200"
        departLane="2" departSpeed="desired" departPos="base"/>
</routes>
