<?xml version="1.0" encoding="UTF-8"?>
<!-- genepi SUMO bridge: a straight single-lane road of 4000 m with a 500 m section at 60 km/h (bottleneck.edg.xml). -->
<nodes>
    <node id="entry" x="0.0" y="0.0" type="priority"/>
    <node id="neck_start" x="2500.0" y="0.0" type="priority"/>
    <node id="neck_end" x="3000.0" y="0.0" type="priority"/>
    <node id="exit" x="4000.0" y="0.0" type="priority"/>
</nodes>
