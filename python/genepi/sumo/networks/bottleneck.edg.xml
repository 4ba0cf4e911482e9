<?xml version="1.0" encoding="UTF-8"?>
<!-- 2500 m at 130 km/h, the bottleneck: 500 m at 60 km/h (16.67 m/s), then 1000 m at 130 km/h.
     Vehicles enter at the start of "approach" and leave at the end of "departure". -->
<edges>
    <edge id="approach" from="entry" to="neck_start" numLanes="1" speed="36.11" length="2500.00"/>
    <edge id="neck" from="neck_start" to="neck_end" numLanes="1" speed="16.67" length="500.00"/>
    <edge id="departure" from="neck_end" to="exit" numLanes="1" speed="36.11" length="1000.00"/>
</edges>
