<?xml version="1.0" encoding="UTF-8"?>
<!-- motorway3: a single edge "main" (3 lanes x 3.5 m, 120 km/h, 5000 m). -->
<edges xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/edges_file.xsd">
    <edge id="main" from="start" to="end" priority="10" numLanes="3" speed="33.33" width="3.50"/>
</edges>
