<?xml version="1.0" encoding="UTF-8"?>
<!-- Edge types of the arterial network (urban roads, 50 km/h). -->
<types xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/types_file.xsd">
    <type id="arterial" priority="3" numLanes="2" speed="13.89" width="3.20"/>
    <type id="cross" priority="2" numLanes="1" speed="13.89" width="3.20"/>
</types>
