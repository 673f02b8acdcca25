cmake_minimum_required(VERSION 3.16.3...3.19.7 FATAL_ERROR)

project(VCPP)

#-----------------------------------------------------------------------------
# Extension meta-information
set(EXTENSION_HOMEPAGE "https://github.com/vcpp-ich/VCPP")
set(EXTENSION_CATEGORY "IGT")
set(EXTENSION_CONTRIBUTORS "VCPP developers")
set(EXTENSION_DESCRIPTION "3-D volume coverage path planning for robot-assisted intracerebral hemorrhage evacuation with a concentric-tube aspiration robot: planning, OpenIGTLink robot link, pre/post-operative comparison and re-planning.")
set(EXTENSION_ICONURL "https://raw.githubusercontent.com/vcpp-ich/VCPP/main/VCPPModule/Resources/Icons/VCPPModule.png")
# the module panel after planning and during execution, as the stand-in test draws it (docs/images)
set(EXTENSION_SCREENSHOTURLS "https://raw.githubusercontent.com/vcpp-ich/VCPP/main/docs/images/panel-planned-aspiration.png https://raw.githubusercontent.com/vcpp-ich/VCPP/main/docs/images/panel-executing.png")
set(EXTENSION_DEPENDS "NA") # Specified as a list or "NA" if no dependencies

#-----------------------------------------------------------------------------
# Extension dependencies
find_package(Slicer REQUIRED)
include(${Slicer_USE_FILE})

#-----------------------------------------------------------------------------
# Extension modules
add_subdirectory(VCPPModule)
## NEXT_MODULE

#-----------------------------------------------------------------------------
include(${Slicer_EXTENSION_GENERATE_CONFIG})
include(${Slicer_EXTENSION_CPACK})
