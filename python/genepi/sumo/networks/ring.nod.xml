<?xml version="1.0" encoding="UTF-8"?>
<!-- genepi SUMO bridge: a single-lane ring of 2000 m, four quarter-circle edges (ring.edg.xml). -->
<nodes>
    <node id="n0" x="318.310" y="0.000" type="priority"/>
    <node id="n1" x="0.000" y="318.310" type="priority"/>
    <node id="n2" x="-318.310" y="0.000" type="priority"/>
    <node id="n3" x="-0.000" y="-318.310" type="priority"/>
</nodes>
