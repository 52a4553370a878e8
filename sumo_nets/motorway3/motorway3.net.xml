<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-12T17:42:29.366198+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="motorway3.nod.xml"/>
        <edge-files value="motorway3.edg.xml"/>
    </input>

    <output>
        <output-file value="motorway3.net.xml"/>
    </output>

    <processing>
        <offset.disable-normalization value="true"/>
    </processing>

    <junctions>
        <no-turnarounds value="true"/>
    </junctions>

</netconvertConfiguration>
-->

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,0.00" convBoundary="0.00,0.00,5000.00,0.00" origBoundary="0.00,0.00,5000.00,0.00" projParameter="!"/>

    <edge id="main" from="start" to="end" priority="10">
        <lane id="main_0" index="0" speed="33.33" length="5000.00" width="3.50" shape="0.00,-8.75 5000.00,-8.75"/>
        <lane id="main_1" index="1" speed="33.33" length="5000.00" width="3.50" shape="0.00,-5.25 5000.00,-5.25"/>
        <lane id="main_2" index="2" speed="33.33" length="5000.00" width="3.50" shape="0.00,-1.75 5000.00,-1.75"/>
    </edge>

    <junction id="end" type="dead_end" x="5000.00" y="0.00" incLanes="main_0 main_1 main_2" intLanes="" shape="5000.00,-10.50 5000.00,0.00"/>
    <junction id="start" type="dead_end" x="0.00" y="0.00" incLanes="" intLanes="" shape="0.00,0.00 0.00,-10.50"/>

</net>
