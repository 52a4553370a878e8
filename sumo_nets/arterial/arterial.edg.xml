<?xml version="1.0" encoding="UTF-8"?>
<!--
  Lane numbers, speeds and widths come from the edge types in arterial.typ.xml.
  Arterial: two lanes per direction, 50 km/h (13.89 m/s), 3.2 m lanes.
    eastbound  eb0 (west_end->j1)  eb1 (j1->j2)  eb2 (j2->j3)  eb3 (j3->east_end)
    westbound  wb3 (east_end->j3)  wb2 (j3->j2)  wb1 (j2->j1)  wb0 (j1->west_end)
  Cross streets: one lane per direction, 50 km/h, 350 m arms.
    nK_in / sK_in lead towards junction jK, nK_out / sK_out lead away from it.
-->
<edges xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/edges_file.xsd">
    <edge id="eb0" from="west_end" to="j1" type="arterial"/>
    <edge id="eb1" from="j1" to="j2" type="arterial"/>
    <edge id="eb2" from="j2" to="j3" type="arterial"/>
    <edge id="eb3" from="j3" to="east_end" type="arterial"/>

    <edge id="wb3" from="east_end" to="j3" type="arterial"/>
    <edge id="wb2" from="j3" to="j2" type="arterial"/>
    <edge id="wb1" from="j2" to="j1" type="arterial"/>
    <edge id="wb0" from="j1" to="west_end" type="arterial"/>

    <edge id="n1_in" from="n1" to="j1" type="cross"/>
    <edge id="n1_out" from="j1" to="n1" type="cross"/>
    <edge id="s1_in" from="s1" to="j1" type="cross"/>
    <edge id="s1_out" from="j1" to="s1" type="cross"/>
    <edge id="n2_in" from="n2" to="j2" type="cross"/>
    <edge id="n2_out" from="j2" to="n2" type="cross"/>
    <edge id="s2_in" from="s2" to="j2" type="cross"/>
    <edge id="s2_out" from="j2" to="s2" type="cross"/>
    <edge id="n3_in" from="n3" to="j3" type="cross"/>
    <edge id="n3_out" from="j3" to="n3" type="cross"/>
    <edge id="s3_in" from="s3" to="j3" type="cross"/>
    <edge id="s3_out" from="j3" to="s3" type="cross"/>
</edges>
