# The layering of the README's architecture picture, checked on the sources, and the check itself
# checked on copies with violations planted.
add_test(NAME layering_check COMMAND python3 ${PROJECT_SOURCE_DIR}/scripts/check_layering.py ${PROJECT_SOURCE_DIR})
add_test(NAME layering_planted_violation_test
         COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/planted_violation_test.sh ${PROJECT_SOURCE_DIR})
